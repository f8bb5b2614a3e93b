"""Make the test subset of PLUS Toolkit's public recordings (PlusLibData, BSD 3-Clause).

Run from the repository root, with the recordings where ``../shared/data/plus`` has them::

    uv run python tests/data/plus/make_subset.py [--source DIR]

Writes, next to this file, every k-th frame of each recording (compressed PLUS sequences read
and written by ``drivers.sequence_io``, all per-frame fields kept), PLUS's segmentation baseline
for the kept frames (its ``ImageSeqFrameIndex`` renumbered to the subset, the original in
``OriginalFrameIndex``) and PLUS's device set configuration unchanged.  The subset keeps the
repository small; the bench (``bench/real_frames.py``) runs on the whole recordings.
"""

from __future__ import annotations

import argparse
import shutil
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[3]
sys.path.insert(0, str(ROOT))

from drivers.sequence_io import read_sequence, write_sequence  # noqa: E402

HERE = Path(__file__).resolve().parent
# recording -> keep every k-th frame
SUBSETS = {
    "USTC_FrameGrabber_ProbeRotationData.igs.mha": 4,
    "USTC_FrameGrabber_RandomStepperMotionData2.igs.mha": 20,
    "Prostate10_video.igs.mhd": 1,
    "BoneUltrasound_L14.igs.mha": 4,
}
BASELINE = "USTC_FrameGrabber_ProbeRotationData_Segmentation_baseline.xml"
COPIED = ("PlusDeviceSet_iCal_CalibrationOnly_FrameGrabber.xml",
          "USTC_FrameGrabber_StepperCalibrationResultBaseline.xml", "LICENSE")


def subset(src: Path, name: str, step: int) -> list[int]:
    seq = read_sequence(src / name)
    keep = [i for i in range(0, len(seq), step) if np.isfinite(seq.timestamps_s[i])]
    out = HERE / (name.replace(".igs.mhd", ".igs.mha"))
    names = sorted(seq.transforms)
    parsed = {"Timestamp", "ImageStatus", *names, *(f"{n}Status" for n in names)}
    write_sequence(
        out, seq.images[keep], seq.timestamps_s[keep],
        {n: np.nan_to_num(seq.transforms[n][keep]) for n in names},
        transform_statuses={n: [seq.transform_statuses[n][i] for i in keep] for n in names},
        image_statuses=[seq.image_statuses[i] for i in keep],
        frame_fields=[{k: v for k, v in seq.frame_fields[i].items() if k not in parsed}
                      for i in keep],
        compress=True, spacing=seq.spacing, image_orientation=seq.image_orientation,
        image_type=seq.image_type, overwrite=True)
    print(f"{out.name}: {len(keep)} of {len(seq)} frames, {out.stat().st_size / 1e6:.2f} MB")
    return keep


def baseline_subset(src: Path, keep: list[int]) -> None:
    root = ET.parse(src / BASELINE).getroot()
    new = ET.Element(root.tag, root.attrib)
    for el in root:
        if el.tag != "TestCase":
            new.append(el)
            continue
        inp = el.find("Input")
        if inp is None:
            continue
        i = int(inp.get("ImageSeqFrameIndex", "-1"))
        if i in keep:
            inp.set("OriginalFrameIndex", str(i))
            inp.set("ImageSeqFrameIndex", str(keep.index(i)))
            new.append(el)
    ET.indent(new)
    ET.ElementTree(new).write(HERE / BASELINE, encoding="utf-8", xml_declaration=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--source", type=Path, default=ROOT.parent / "shared" / "data" / "plus")
    args = ap.parse_args()
    kept = {name: subset(args.source, name, step) for name, step in SUBSETS.items()}
    baseline_subset(args.source, kept["USTC_FrameGrabber_ProbeRotationData.igs.mha"])
    for name in COPIED:
        shutil.copyfile(args.source / name, HERE / name)


if __name__ == "__main__":
    main()
