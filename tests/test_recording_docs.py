"""The h5py example of docs/recording-format.md runs as written, on a killed writer's file."""
from __future__ import annotations

import contextlib
import io
import re
import shutil
from pathlib import Path

import pytest

from sinks.hdf5 import HDF5Sink
from sinks.synthetic import synthetic_session

pytestmark = pytest.mark.timeout(30)

DOC = Path(__file__).resolve().parents[1] / "docs" / "recording-format.md"


def test_h5py_example_runs_on_an_interrupted_file(tmp_path):
    text = DOC.read_text(encoding="utf-8")
    code = re.search(r"Python \(h5py only\):\n```python\n(.*?)```", text, re.S).group(1)
    live = tmp_path / "live.h5"
    recs = list(synthetic_session(4, status=""))
    sink = HDF5Sink(live)
    for r in recs:
        sink.handle(r)
    killed = tmp_path / "killed.h5"
    shutil.copyfile(live, killed)           # as a kill -9 leaves it: still marked open for write
    sink.close()
    code = code.replace('"S01-20261214T140000Z.h5"', repr(str(killed)))
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        exec(compile(code, str(DOC), "exec"), {})
    printed = out.getvalue()
    assert printed.startswith("running [")
    steps = [r for r in recs if type(r).__name__ == "StepResult"]
    assert f"{steps[1].frequency_hz:.4f}"[:5] in printed.replace("\n", " ")
