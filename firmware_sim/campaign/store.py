"""The results store: every finished sample appended to ``OUT/samples.jsonl`` as it arrives.

One JSON object per line, each written with one ``write`` and fsync'd before the next sample is
awaited, so a client killed at any moment loses at most the sample being written.  The first line
is the campaign's identity (seed, campaign tables, flight, controller): a rerun with the same
arguments resumes (runs only the missing samples), a larger ``--samples`` extends, and a rerun
with another seed, robot or campaign file is refused before anything is written.  A torn last
line (the client died mid-write) is cut off and its sample flown again; any other damaged line
is refused.  An exclusive lock keeps two clients from writing one folder."""
from __future__ import annotations

import base64
import fcntl
import json
import os
from pathlib import Path

import numpy as np

from codegen.robot import ConfigError

LOG_NAME = "samples.jsonl"
FORMAT = "mpcgen campaign samples v1"
# identity keys, in the order a mismatch is reported, with the words a refusal uses
IDENTITY = (("seed", "seed"), ("controller", "controller (robot file, horizon, ts, float or solver folder)"),
            ("campaign", "campaign file"), ("flight", "flight (scenario, --seconds)"))


def encode_series(series: np.ndarray) -> dict:
    a = np.ascontiguousarray(series, dtype="<f4")
    return {"shape": list(a.shape), "f4_base64": base64.b64encode(a.tobytes()).decode("ascii")}


def decode_series(blob: dict) -> np.ndarray:
    return np.frombuffer(base64.b64decode(blob["f4_base64"]), dtype="<f4").reshape(blob["shape"]).astype(np.float32)


def _describe(key: str, value) -> str:
    if key == "seed":
        return f"seed {value}"
    text = json.dumps(value, sort_keys=True)
    return text if len(text) <= 60 else text[:57] + "..."


def check_folder(out: Path) -> None:
    """ConfigError unless ``out`` is absent, an empty folder or a campaign folder (with a log)."""
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise ConfigError(f"--out {out}: exists and is not a folder")
    if out.is_dir() and any(out.iterdir()) and not (out / LOG_NAME).is_file():
        raise ConfigError(f"--out {out}: folder is not empty and holds no campaign log ({LOG_NAME}); "
                          "not writing there")


class SampleLog:
    """The append-only log of one campaign folder (open with :meth:`open`, close when done)."""

    def __init__(self, path: Path, fh, identity: dict, rows: dict[int, dict]):
        self.path, self._fh, self.identity, self.rows = path, fh, identity, rows

    @classmethod
    def open(cls, out: Path, identity: dict) -> "SampleLog":
        """Open (or start) the log in ``out``; ConfigError in one line if ``out`` holds another
        campaign, something that is not a campaign, or a log another client is writing."""
        out = Path(out)
        path = out / LOG_NAME
        check_folder(out)
        try:
            out.mkdir(parents=True, exist_ok=True)
            fh = open(path, "a+b")
        except OSError as err:
            raise ConfigError(f"--out {out}: cannot write there: {err.strerror}") from None
        try:
            fcntl.flock(fh.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            fh.close()
            raise ConfigError(f"--out {out}: another mpcgen campaign is writing this folder") from None
        try:
            rows = cls._read(fh, path, identity)
        except BaseException:
            fh.close()
            raise
        return cls(path, fh, identity, rows)

    @staticmethod
    def _read(fh, path: Path, identity: dict) -> dict[int, dict]:
        fh.seek(0)
        data = fh.read()
        if not data:
            SampleLog._write_line(fh, json.dumps({"format": FORMAT, "identity": identity}, separators=(",", ":")))
            return {}
        lines = data.split(b"\n")
        complete, tail = lines[:-1], lines[-1]         # tail: b"" when the file ends with a newline
        good_end = len(data) - len(tail)
        records = []
        for n, line in enumerate(complete):
            try:
                records.append(json.loads(line))
            except (json.JSONDecodeError, UnicodeDecodeError):
                if n == len(complete) - 1 and not tail:
                    good_end -= len(line) + 1          # a last line torn after its newline: cut it
                    break
                raise ConfigError(f"{path}: line {n + 1} is damaged (not the last line, so not a torn "
                                  "write); move the folder aside") from None
        if not records or records[0].get("format") != FORMAT:
            raise ConfigError(f"{path}: not an mpcgen campaign log")
        stored = records[0]["identity"]
        for key, words in IDENTITY:
            if json.dumps(stored.get(key), sort_keys=True) != json.dumps(identity.get(key), sort_keys=True):
                raise ConfigError(f"--out {path.parent}: holds a campaign with another {words} "
                                  f"({_describe(key, stored.get(key))}); use another --out (nothing was changed)")
        if good_end != len(data):                      # drop the torn line before appending
            fh.truncate(good_end)
            os.fsync(fh.fileno())
        rows: dict[int, dict] = {}
        for rec in records[1:]:
            rows.setdefault(int(rec["row"]["index"]), rec)
        return rows

    @staticmethod
    def _write_line(fh, line: str) -> None:
        fh.seek(0, os.SEEK_END)
        fh.write((line + "\n").encode())
        fh.flush()
        os.fsync(fh.fileno())

    def append(self, result: dict) -> None:
        """Record one finished sample (``{"row": ..., "series": ndarray}``) durably."""
        line = json.dumps({"row": result["row"], "series": encode_series(result["series"])}, separators=(",", ":"))
        self._write_line(self._fh, line)
        self.rows.setdefault(int(result["row"]["index"]), json.loads(line))   # as a resumed run reads it

    def missing(self, n: int) -> list[int]:
        return [i for i in range(n) if i not in self.rows]

    def results(self, n: int) -> tuple[list[dict], np.ndarray]:
        """Rows and error series of samples 0..n-1 (every one must be in the log)."""
        missing = self.missing(n)
        if missing:
            from firmware_sim.campaign.sample import CampaignError  # noqa: PLC0415
            raise CampaignError(f"campaign incomplete: {len(missing)} samples missing (e.g. {missing[:5]})")
        recs = [self.rows[i] for i in range(n)]
        return [r["row"] for r in recs], np.stack([decode_series(r["series"]) for r in recs])

    def close(self) -> None:
        if self._fh is not None:
            self._fh.close()                           # releases the lock
            self._fh = None
