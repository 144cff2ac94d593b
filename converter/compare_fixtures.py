#!/usr/bin/env python3
"""Compare regenerated golden fixtures with the committed ones (tests/fixtures/).

    python3 converter/compare_fixtures.py [--fresh DIR] [--committed DIR]

Without --fresh it regenerates every fixture (converter/fixtures.py) into a
temporary folder first.  It prints, per file and tolerance, the largest
difference and its share of the bound, then every problem; the exit status is
1 if there is one.

What is exact and what has a tolerance (converter/tolerances.py): the list of
files, every safetensors header (tensor names, dtypes, shapes, offsets and the
metadata; the `writer_*` keys, which describe the machine that wrote the file,
must be present but may differ), every byte that is not a tensor value, how
far a truncated file reaches, the input tensors of the case files (EXACT) and
the checkpoints' archive entries other than tensor storage.  The tensor values
PyTorch computes have the tolerance `TENSOR_TOLERANCES` names for them; a
tensor that none names is a problem, so a new kind of fixture tensor must be
given one here.
"""

from __future__ import annotations

import argparse
import io
import json
import re
import struct
import sys
import tempfile
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from tolerances import ACTIVATIONS, ATTENTION, EXACT, PREDICTION, WEIGHTS, Tolerance, check

REPO = Path(__file__).resolve().parent.parent
#: Metadata keys that describe the writer's machine (converter/fixtures.py: writer_metadata).
WRITER_PREFIX = "writer_"

_CASE = r"[a-z0-9_]+"
#: (file name pattern, tensor name pattern, tolerance), first match wins.
TENSOR_TOLERANCES: list[tuple[str, str, Tolerance]] = [
    (r".*\.weights\.safetensors", r".+", WEIGHTS),
    (r".*\.(cases|maps)\.safetensors", rf"{_CASE}\.(scene|normalised)\.{_CASE}", EXACT),
    (r".*\.(cases|maps)\.safetensors", rf"{_CASE}\.(embed|cmt\.\d+|cmt_out|st\.\d+|st_out)", ACTIVATIONS),
    (r".*\.(cases|maps)\.safetensors", rf"({_CASE}\.prediction(_normalised|_all)?|batch\.{_CASE}\.prediction)",
     PREDICTION),
    (r".*\.maps\.safetensors", rf"{_CASE}\.(cmt|st)_attention", ATTENTION),
]

_DTYPES = {"F64": "<f8", "F32": "<f4", "F16": "<f2", "I64": "<i8", "I32": "<i4", "I16": "<i2", "I8": "i1",
           "U8": "u1", "BOOL": "?"}


def tolerance_for(file: str, tensor: str) -> Tolerance:
    """The tolerance of tensor `tensor` of fixture file `file` (a name, not a path)."""
    for file_pattern, tensor_pattern, tol in TENSOR_TOLERANCES:
        if re.fullmatch(file_pattern, file) and re.fullmatch(tensor_pattern, tensor):
            return tol
    raise KeyError(f"{file}: no tolerance is named for tensor {tensor!r} (compare_fixtures.TENSOR_TOLERANCES)")


@dataclass
class Report:
    """The outcome of a comparison: problems (empty = equal within tolerance) and the largest differences."""

    problems: list[str] = field(default_factory=list)
    #: file -> tolerance name -> (largest |difference|, largest difference / bound, tensor of the latter)
    worst: dict[str, dict[str, tuple[float, float, str]]] = field(default_factory=dict)
    #: file -> (fresh writer, committed writer), from the `writer_*` metadata
    writers: dict[str, tuple[dict[str, str], dict[str, str]]] = field(default_factory=dict)

    def note(self, file: str, tol: Tolerance, tensor: str, diff: float, ratio: float) -> None:
        old = self.worst.setdefault(file, {}).get(tol.name, (0.0, 0.0, "-"))
        self.worst[file][tol.name] = (max(old[0], diff), ratio, tensor) if ratio > old[1] else \
            (max(old[0], diff), old[1], old[2])

    def text(self) -> str:
        lines = []
        for file in sorted(self.worst):
            parts = [f"{name} max|d| {d:.2e} ({r:.2f} of the bound, {t})" for name, (d, r, t) in
                     sorted(self.worst[file].items()) if name != EXACT.name]
            lines.append(f"{file}: " + ("; ".join(parts) if parts else "exact"))
        if self.problems:
            seen = {json.dumps(w, sort_keys=True) for w in self.writers.values() if w[0] or w[1]}
            for w in sorted(seen):
                fresh, committed = json.loads(w)
                lines.append(f"written here by: {fresh or '(no writer_* metadata)'}")
                lines.append(f"committed written by: {committed or '(no writer_* metadata)'}")
            lines.append(f"{len(self.problems)} problems:")
            lines.extend(f"  {p}" for p in self.problems)
        return "\n".join(lines)


@dataclass
class _Safetensors:
    entries: dict[str, dict]  # the header without __metadata__
    metadata: dict[str, str] | None
    header_len: int
    data: bytes
    length: int

    @property
    def declared(self) -> int:
        """Bytes of tensor data the header describes."""
        return max((e["data_offsets"][1] for e in self.entries.values()), default=0)


def _read_safetensors(raw: bytes) -> _Safetensors | None:
    """The parts of a safetensors file, also of a truncated one; None if `raw` has no readable header."""
    if len(raw) < 8:
        return None
    n = struct.unpack("<Q", raw[:8])[0]
    if n > len(raw) - 8:
        return None
    try:
        header = json.loads(raw[8:8 + n])
    except ValueError:
        return None
    if not isinstance(header, dict):
        return None
    metadata = header.pop("__metadata__", None)
    return _Safetensors(header, metadata, n, raw[8 + n:], len(raw))


def _split_writer(md: dict[str, str] | None) -> tuple[dict[str, str] | None, dict[str, str]]:
    if md is None:
        return None, {}
    return ({k: v for k, v in md.items() if not k.startswith(WRITER_PREFIX)},
            {k: v for k, v in md.items() if k.startswith(WRITER_PREFIX)})


def compare_safetensors(file: str, fresh_raw: bytes, committed_raw: bytes, report: Report) -> None:
    """Compare two safetensors files (bytes) named `file`, adding to `report`."""
    fresh, committed = _read_safetensors(fresh_raw), _read_safetensors(committed_raw)
    if fresh is None or committed is None:  # not a safetensors header (an empty file, garbage): the bytes
        if fresh_raw != committed_raw:
            report.problems.append(f"{file}: the bytes differ ({len(fresh_raw)} here, {len(committed_raw)} "
                                   f"committed) and are not a safetensors file")
        return
    name = Path(file).name
    md_f, writer_f = _split_writer(fresh.metadata)
    md_c, writer_c = _split_writer(committed.metadata)
    report.writers[file] = (writer_f, writer_c)
    if md_f != md_c:
        if md_f is None or md_c is None:
            report.problems.append(f"{file}: metadata {'absent' if md_f is None else 'present'} here, "
                                   f"{'absent' if md_c is None else 'present'} in the committed file")
        else:
            keys = sorted(k for k in set(md_f) | set(md_c) if md_f.get(k) != md_c.get(k))
            report.problems.append(f"{file}: metadata differs at {keys}: here "
                                   f"{ {k: md_f.get(k) for k in keys} }, committed { {k: md_c.get(k) for k in keys} }")
    if fresh.entries != committed.entries:
        only_f, only_c = sorted(set(fresh.entries) - set(committed.entries)), sorted(set(committed.entries) - set(fresh.entries))
        changed = sorted(k for k in set(fresh.entries) & set(committed.entries) if fresh.entries[k] != committed.entries[k])
        report.problems.append(f"{file}: tensors differ: only here {only_f}, only committed {only_c}, dtype / shape / "
                               f"offsets differ {[(k, fresh.entries[k], committed.entries[k]) for k in changed[:3]]}")
        return
    # A truncated file (bad/header_only, bad/truncated) must be cut at the same place: after the same
    # number of data bytes, or at the same fraction of the whole file (the header lengths differ by the
    # writer's description, so "the first half" holds different amounts of data).
    full_f, full_c = 8 + fresh.header_len + fresh.declared, 8 + committed.header_len + committed.declared
    truncated = len(fresh.data) < fresh.declared or len(committed.data) < committed.declared
    same_cut = len(fresh.data) == len(committed.data) or \
        abs(fresh.length * full_c - committed.length * full_f) < max(full_f, full_c)
    if truncated and not same_cut:
        report.problems.append(f"{file}: truncated at {fresh.length} of {full_f} bytes here, "
                               f"{committed.length} of {full_c} committed")
    if not truncated and (len(fresh.data) != fresh.declared or len(committed.data) != committed.declared):
        tail_f, tail_c = fresh.data[fresh.declared:], committed.data[committed.declared:]
        if tail_f != tail_c:
            report.problems.append(f"{file}: the bytes after the tensor data differ")
    for tensor, entry in sorted(fresh.entries.items(), key=lambda kv: kv[1]["data_offsets"]):
        dtype = _DTYPES.get(entry["dtype"])
        start, end = entry["data_offsets"]
        if dtype is None:  # a dtype numpy cannot read: the bytes
            if fresh.data[start:end] != committed.data[start:end]:
                report.problems.append(f"{file}: {tensor} ({entry['dtype']}): the bytes differ")
            continue
        size = np.dtype(dtype).itemsize
        # elements both files hold (all of them, unless the file is truncated)
        count = (max(0, min(end, len(fresh.data), len(committed.data)) - start)) // size
        if count == 0:
            continue
        values_f = np.frombuffer(fresh.data, dtype, count, start)
        values_c = np.frombuffer(committed.data, dtype, count, start)
        if count * size == end - start:
            values_f, values_c = values_f.reshape(entry["shape"]), values_c.reshape(entry["shape"])
        try:
            tol = tolerance_for(name, tensor)
        except KeyError as err:
            report.problems.append(str(err.args[0]))
            continue
        problem, diff, ratio = check(f"{file}: {tensor}", values_f, values_c, tol)
        if problem:
            report.problems.append(problem)
        report.note(file, tol, tensor, diff, ratio)


def _compare_objects(file: str, where: str, fresh, committed, tol: Tolerance, report: Report) -> None:
    """Recursively compare what torch.load gave; tensors under `tol`, everything else exactly."""
    import torch

    if isinstance(fresh, torch.Tensor) and isinstance(committed, torch.Tensor):
        if fresh.dtype != committed.dtype or fresh.shape != committed.shape:
            report.problems.append(f"{file}: {where}: {fresh.dtype} {list(fresh.shape)} here, "
                                   f"{committed.dtype} {list(committed.shape)} committed")
            return
        problem, diff, ratio = check(f"{file}: {where}", fresh.numpy(), committed.numpy(), tol)
        if problem:
            report.problems.append(problem)
        report.note(file, tol, where, diff, ratio)
    elif isinstance(fresh, dict) and isinstance(committed, dict):
        if list(fresh) != list(committed):
            report.problems.append(f"{file}: {where}: keys {list(fresh)} here, {list(committed)} committed")
            return
        for key in fresh:
            sub = WEIGHTS if where == "" and key == "model" else tol
            _compare_objects(file, f"{where}[{key!r}]", fresh[key], committed[key], sub, report)
    elif isinstance(fresh, (list, tuple)) and type(fresh) is type(committed) and len(fresh) == len(committed):
        for i, (a, b) in enumerate(zip(fresh, committed)):
            _compare_objects(file, f"{where}[{i}]", a, b, tol, report)
    elif type(fresh) is not type(committed) or fresh != committed:
        report.problems.append(f"{file}: {where}: {fresh!r} here, {committed!r} committed")


def compare_checkpoint(file: str, fresh_raw: bytes, committed_raw: bytes, report: Report) -> None:
    """Compare two torch.save archives: entry names and every entry but tensor storage exactly (the pickled
    structure, the pinned serialization id); the state dict `model` under WEIGHTS; the rest exactly."""
    import torch

    with zipfile.ZipFile(io.BytesIO(fresh_raw)) as zf, zipfile.ZipFile(io.BytesIO(committed_raw)) as zc:
        names_f, names_c = zf.namelist(), zc.namelist()
        if names_f != names_c:
            report.problems.append(f"{file}: archive entries {names_f} here, {names_c} committed")
            return
        for entry in names_f:
            if re.fullmatch(r"[^/]+/data/\d+", entry):
                continue  # tensor storage: compared as tensors below
            if zf.read(entry) != zc.read(entry):
                report.problems.append(f"{file}: archive entry {entry} differs")
    fresh = torch.load(io.BytesIO(fresh_raw), map_location="cpu", weights_only=True)
    committed = torch.load(io.BytesIO(committed_raw), map_location="cpu", weights_only=True)
    _compare_objects(file, "", fresh, committed, EXACT, report)


def compare_files(file: str, fresh: Path, committed: Path, report: Report) -> None:
    """Compare one fixture file; `file` is its name relative to the fixture folder."""
    fresh_raw, committed_raw = fresh.read_bytes(), committed.read_bytes()
    if file.endswith(".safetensors"):
        compare_safetensors(file, fresh_raw, committed_raw, report)
    elif file.endswith(".pth.tar"):
        compare_checkpoint(file, fresh_raw, committed_raw, report)
    elif fresh_raw != committed_raw:
        report.problems.append(f"{file}: the bytes differ")


def compare_dirs(fresh: Path, committed: Path) -> Report:
    """Compare every file of two fixture folders."""
    report = Report()
    files_f = sorted(str(p.relative_to(fresh)) for p in fresh.rglob("*") if p.is_file())
    files_c = sorted(str(p.relative_to(committed)) for p in committed.rglob("*") if p.is_file())
    if files_f != files_c:
        report.problems.append(f"files only here: {sorted(set(files_f) - set(files_c))}, only committed: "
                               f"{sorted(set(files_c) - set(files_f))}")
    for file in sorted(set(files_f) & set(files_c)):
        compare_files(file, fresh / file, committed / file, report)
    return report


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="compare_fixtures.py", description=__doc__.splitlines()[0])
    parser.add_argument("--fresh", type=Path, help="regenerated fixtures (default: regenerate into a temporary folder)")
    parser.add_argument("--committed", type=Path, default=REPO / "tests" / "fixtures", help="default: tests/fixtures")
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        fresh = args.fresh
        if fresh is None:
            import fixtures

            fresh = Path(tmp)
            fixtures.generate(fresh)
        report = compare_dirs(fresh, args.committed)
    print(report.text())
    return 1 if report.problems else 0


if __name__ == "__main__":
    sys.exit(main())
