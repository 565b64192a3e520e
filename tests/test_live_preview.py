"""The live view sooner than the engine's block (lab.live_preview + RerunSink.preview): the
engine sees the very same blocks and records, the view every sample once, in order, before
the engine's block; the Rerun file is the same as without pieces; a failing preview never
reaches the engine."""
from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
import rerun as rr
from rerun.chunk import RrdReader

from daq.acquisition import Block
from lab.live_preview import (PreviewAcquisition, join_blocks, live_preview, preview_piece)
from model import build_model, resolve_subject
from protocols import records as R
from protocols.engine import SweepEngine
from protocols.plan import make_plan
from protocols.spec import load_protocol
from sinks import rerun_view as RV
from support.engine_fakes import FakeRig, ListSink, default_t

pytestmark = pytest.mark.timeout(180)


class PreviewLog(ListSink):
    """A sink that also takes previews; one log of both, in the order they came."""

    def preview(self, block):
        self.records.append(("preview", block))


def run_engine(preview: bool, sink: ListSink) -> FakeRig:
    p = load_protocol("quick")
    plan = make_plan(p)
    st = R.SessionStarted("s1", p.name, "2026-01-01T00:00:00Z", "0", 1000.0, "", "", "", {},
                          tuple(s.to_dict() for s in plan))
    rig = FakeRig(noise=0.0)
    engine_rig = live_preview(rig, sink, speed=1.0, block_s=0.1) if preview else rig
    assert (engine_rig is rig) is not preview
    end = SweepEngine(engine_rig, plan, [sink], protocol=p, predict=default_t, started=st).run()
    assert end.status == "completed" and end.steps_completed == 5
    return rig


def test_engine_sees_the_same_blocks_and_records_and_the_view_each_sample_once_sooner():
    plain, shown = ListSink(), PreviewLog()
    run_engine(False, plain)
    run_engine(True, shown)
    records = [r for r in shown.records if not isinstance(r, tuple)]
    assert len(records) == len(plain.records)
    for a, b in zip(plain.records, records):
        assert type(a) is type(b)
        if isinstance(a, R.RawBlock):
            assert a.first_sample == b.first_sample and a.lost_samples == b.lost_samples
            np.testing.assert_array_equal(a.feet_m_s2, b.feet_m_s2)
            np.testing.assert_array_equal(a.head_m_s2, b.head_m_s2)
        elif isinstance(a, R.StepResult):
            assert a == b
    # every sample previewed exactly once, in order, in pieces of 20 (20 ms at 1x), each
    # before the engine's block that holds it
    pieces = [b for kind, b in (r for r in shown.records if isinstance(r, tuple))]
    assert max(len(b.feet_m_s2) for b in pieces) == 20
    starts = [b.first_sample for b in pieces]
    assert starts == sorted(starts)
    np.testing.assert_array_equal(np.concatenate([b.feet_m_s2 for b in pieces]),
                                  np.concatenate([b.feet_m_s2 for b in shown.of(R.RawBlock)]))
    shown_until = 0
    for r in shown.records:
        if isinstance(r, tuple):
            assert r[1].first_sample == shown_until
            shown_until += len(r[1].feet_m_s2)
        elif isinstance(r, R.RawBlock):
            assert r.first_sample + len(r.feet_m_s2) <= shown_until


def test_pieces_join_into_the_block_and_only_below_5x_real_time():
    parts = [Block(0, 1000.0, np.arange(3.0), np.arange(3.0), 1, False, {"feet": 1}),
             Block(3, 1000.0, np.arange(2.0), np.arange(2.0), 2, True, {"feet": 1, "head": 1})]
    j = join_blocks(parts)
    assert j.first_sample == 0 and j.lost_samples == 3 and j.clipping
    assert j.lost_by_node == {"feet": 2, "head": 1} and j.feet_m_s2.tolist() == [0, 1, 2, 0, 1]
    assert preview_piece(1000.0, 1.0, 100) == 20
    assert preview_piece(1000.0, 4.0, 100) == 80
    assert preview_piece(1000.0, 5.0, 100) is None           # a block takes <= 20 ms anyway
    assert preview_piece(1000.0, float("inf"), 100) is None  # --speed max
    rig = FakeRig()
    assert live_preview(rig, None, 1.0, 0.1) is rig          # no view: no pieces
    assert live_preview(rig, ListSink(), 1.0, 0.1) is rig    # a sink without preview


def test_a_failing_preview_never_reaches_the_engine():
    rig = FakeRig(noise=0.0)

    def broken(block):
        raise RuntimeError("view gone")

    acq = PreviewAcquisition(rig.acquisition, broken, 30)
    acq.start()
    blk = acq.read_block(100)                               # 4 pieces of 25
    assert blk.first_sample == 0 and len(blk.feet_m_s2) == 100
    assert acq.read_block(100).first_sample == 100 and acq.newest_sample() == 199


def _rrd_rows(path: Path) -> dict[str, tuple[np.ndarray, np.ndarray, int]]:
    """entity -> (rig_time ns, scalar values, number of chunks) of the temporal rows."""
    got: dict[str, list] = {}
    for ch in RrdReader(str(path)).stream():
        if ch.is_static:
            continue
        b = ch.to_record_batch()
        if "Scalars:scalars" not in b.schema.names:
            continue
        t = b.column("rig_time").cast("int64").to_numpy()
        v = np.array([x[0] for x in b.column("Scalars:scalars").to_pylist()])
        got.setdefault(ch.entity_path, []).append((t, v))
    out = {}
    for path, parts in got.items():
        t = np.concatenate([p[0] for p in parts])
        v = np.concatenate([p[1] for p in parts])
        o = np.argsort(t, kind="stable")
        out[path] = (t[o], v[o], len(parts))
    return out


def test_rerun_file_is_the_same_with_previews(tmp_path):
    """Pieces shown first, then the engine's blocks: every sample once, the predicted head the
    same (its filter state runs across the pieces), the drive rows once per block."""
    model = build_model("us-50th-male")
    path = resolve_subject("us-50th-male")
    fs = 1000.0
    start = R.SessionStarted("us-50th-male", "quick", "", "0", fs, Path(path).read_text(), "",
                             "", model.to_dict(), ())
    rng = np.random.default_rng(3)
    blocks = [R.RawBlock(k * 100, fs, rng.normal(size=100), rng.normal(size=100), 1.5, 8.0)
              for k in range(12)]
    files = {}
    for with_pieces in (False, True):
        stream = rr.RecordingStream("wbvlab-test")
        out = tmp_path / f"p{with_pieces}.rrd"
        stream.set_sinks(rr.FileSink(str(out)))
        errors: list[str] = []
        clock = iter(np.arange(0, 100, 0.02))             # a send every piece (20 ms apart)
        sink = RV.RerunSink(stream, on_error=errors.append, strict=True,
                            clock=lambda: float(next(clock)))
        sink.handle(start)
        for b in blocks:
            if with_pieces:
                for a in range(0, 100, 20):
                    sink.preview(dataclasses.replace(b, first_sample=b.first_sample + a,
                                                     feet_m_s2=b.feet_m_s2[a:a + 20],
                                                     head_m_s2=b.head_m_s2[a:a + 20]))
            sink.handle(b)
        sink.close()
        stream.flush()
        stream.disconnect()
        assert errors == []
        files[with_pieces] = _rrd_rows(out)
    plain, pieces = files[False], files[True]
    for entity in (RV.FEET, RV.HEAD, RV.HEAD_PRED, RV.DRIVE_V, RV.DRIVE_HZ):
        np.testing.assert_array_equal(pieces[entity][0], plain[entity][0])
        np.testing.assert_allclose(pieces[entity][1], plain[entity][1], rtol=0, atol=1e-12)
    assert pieces[RV.FEET][0].size == 1200 and pieces[RV.DRIVE_V][0].size == 12
    assert pieces[RV.FEET][2] >= 5 * plain[RV.FEET][2]         # sent piece by piece


def test_a_sweep_at_4x_shows_pieces_and_its_view_matches_the_recording(tmp_path, monkeypatch):
    """`wbv sweep --speed 4 --rrd` (below 5x: pieces of at most 80 samples, 2 x 50 a block): the
    .rrd read back with rerun's reader matches the HDF5 sample for sample; pieces were sent."""
    import io
    import lab.session
    from lab.options import SweepOptions
    from test_rerun_view import check_rrd_matches_hdf5
    monkeypatch.setenv("WBVLAB_HOME", str(tmp_path / "home"))
    monkeypatch.delenv("DISPLAY", raising=False)
    pieces: list[int] = []
    real = lab.session.live_preview

    def spy(rig, sink, speed, block_s):
        engine_rig = real(rig, sink, speed, block_s)
        pieces.append(engine_rig.acquisition.piece)
        return engine_rig

    monkeypatch.setattr(lab.session, "live_preview", spy)
    out, err = io.StringIO(), io.StringIO()
    code = lab.session.run_sweep(SweepOptions(
        subject="us-50th-male", protocol="quick", speed=4, yes=True, quiet=True,
        out_dir=tmp_path / "rec", no_view=False, rrd=tmp_path / "v.rrd"), out=out, err=err)
    assert code == 0, err.getvalue()
    assert pieces == [80]
    (h5,) = (tmp_path / "rec").glob("*.h5")
    check_rrd_matches_hdf5(tmp_path / "v.rrd", h5)
    sizes = [ch.num_rows for ch in RrdReader(str(tmp_path / "v.rrd")).stream()
             if ch.entity_path == RV.FEET and not ch.is_static]
    # sent piece by piece where the pieces came apart in wall time (pieces that arrive together
    # are sent together: the sink's 10 ms pacing), so some sends are smaller than a block
    assert sum(sizes) > 10_000 and min(sizes) <= 50, sizes[:20]
