"""The report room, in order: stage the output folder, measure (fly every planned run, summarise),
write (figures, trajectories, report.json, report.md), publish.  An error anywhere leaves --out
as it was (codegen.output.staged_folder); a rerun into an earlier report replaces its files and
drops its figures this run did not draw, and leaves any other file alone."""
from __future__ import annotations

from codegen.output import staged_folder

from .flights import measure
from .output import write_report
from .spec import ReportRequest


def report(req: ReportRequest) -> dict:
    earlier = (req.out / "report.json").is_file()
    with staged_folder(req.out, stale=("figures/*.png",) if earlier else ()) as partial:
        doc = write_report(partial, measure(req), req.command)
    return doc
