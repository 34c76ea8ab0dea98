"""Writing a benchmark: BENCHMARKS.md, its PNG and the JSON, all-or-nothing through
codegen/output.py (a failure leaves the folder as it was)."""
from __future__ import annotations

import json
import os
from pathlib import Path

from codegen.output import write_files, write_text_atomically

from .markdown import markdown
from .plot import time_vs_horizon_png
from .spec import MD_NAME, PNG_NAME, png_name, scenario_view


def publish(report: dict, out_dir: Path, json_path: Path) -> list[Path]:
    """Write the three files (the JSON beside them when it is inside ``out_dir``); returns their paths."""
    out_dir, json_path = Path(out_dir), Path(json_path)
    try:
        json_rel = os.path.relpath(json_path, out_dir)
    except ValueError:
        json_rel = str(json_path)
    text = json.dumps(report, indent=2) + "\n"
    files: dict[str, str | bytes] = {MD_NAME: markdown(report, PNG_NAME, json_rel)}
    if "scenarios" in report:
        for name in report["scenarios"]:
            files[png_name(report, name)] = time_vs_horizon_png(scenario_view(report, name))
    else:
        files[PNG_NAME] = time_vs_horizon_png(report)
    inside = not json_rel.startswith("..") and not os.path.isabs(json_rel)
    if inside:
        files[json_rel] = text
    write_files(out_dir, files)
    if not inside:
        write_text_atomically(json_path, text, "--json")
    return [out_dir / MD_NAME, *(out_dir / f for f in files if f.endswith(".png")), json_path]
