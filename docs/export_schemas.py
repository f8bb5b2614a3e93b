"""Export the JSON schemas of the documented file formats into docs/ (run after changing them):

    uv run python docs/export_schemas.py

``tests/test_calibrate_probe_job.py::test_schema_in_docs_is_current`` fails when a committed
schema is out of date.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from pydantic import TypeAdapter  # noqa: E402

from daemon.guidance.probe_job import ProbeObservations  # noqa: E402
from daemon.handeye_files import HandEyeObservations  # noqa: E402
from protocol.results import JobResult  # noqa: E402

SCHEMAS: dict[str, Any] = {
    "probe-observations.schema.json": ProbeObservations,
    "handeye-observations.schema.json": HandEyeObservations,
    # what a job's ``result`` is on the wire, by its ``kind`` (protocol/results.py)
    "job-result.schema.json": JobResult,
}


def render(model: Any) -> str:
    schema = TypeAdapter(model).json_schema()
    return json.dumps(schema, indent=1, sort_keys=True) + "\n"


def main() -> None:
    for name, model in SCHEMAS.items():
        (ROOT / "docs" / name).write_text(render(model))
        print(f"wrote docs/{name}")


if __name__ == "__main__":
    main()
