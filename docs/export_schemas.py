"""Export the JSON schemas of the documented file formats into docs/ (run after changing them):

    uv run python docs/export_schemas.py

tests/test_docs_schemas.py fails when a committed schema is out of date.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from daemon.guidance.probe_job import ProbeObservations  # noqa: E402
from daemon.handeye_files import HandEyeObservations  # noqa: E402

SCHEMAS = {
    "probe-observations.schema.json": ProbeObservations,
    "handeye-observations.schema.json": HandEyeObservations,
}


def render(model: type) -> str:
    return json.dumps(model.model_json_schema(), indent=1, sort_keys=True) + "\n"  # type: ignore[attr-defined]


def main() -> None:
    for name, model in SCHEMAS.items():
        (ROOT / "docs" / name).write_text(render(model))
        print(f"wrote docs/{name}")


if __name__ == "__main__":
    main()
