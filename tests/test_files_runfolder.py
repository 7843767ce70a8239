"""The run folder and the tick log as files: exclusive claims, writes that never replace a symlink or
a device, strict reading back, streaming metrics equal to the whole-log ones, a .mat built from the
CSV equal to scipy's."""

from __future__ import annotations

import json
import math
import os
import stat
import threading

import numpy as np
import pytest
from scipy.io import loadmat, savemat

from pneumo_cli import export, runfolder
from pneumo_cli.metrics import RunningMetrics, timing_metrics, tracking_metrics
from pneumo_cli.recorder import COLUMNS, LogError, Recorder, iter_csv, read_csv, read_decimated
from pneumo_cli.session import RunRequest, simulate


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """One real closed-loop run (1.2 s, a step: the rise ends at 1 s, so there is an after-rise part)."""
    folder = tmp_path_factory.mktemp("runs") / "step"
    with pytest.MonkeyPatch.context() as patch:
        patch.setenv("PNEUMO_FAST", "0")  # the plain loop: these tests need its per-tick timings
        outcome = simulate(RunRequest(ctrl="backstepping", traj="step-20mm", duration=1.2, plots=False, out=folder))
    return outcome


# ---------------------------------------------------------------------------------- claims


def test_a_second_claim_of_a_folder_in_use_is_refused(tmp_path):
    folder = tmp_path / "run"
    first = runfolder.claim(folder)
    try:
        with pytest.raises(runfolder.RunFolderError, match=r"in use by another pneumo process \(pid \d+"):
            runfolder.claim(folder)
        with pytest.raises(runfolder.RunFolderError, match="in use"):
            runfolder.check_folder_option(folder)
    finally:
        first.release()
    assert not (folder / runfolder.LOCK).exists()
    runfolder.claim(folder).release()  # free again once released


def test_concurrent_claims_let_exactly_one_writer_in(tmp_path):
    folder = tmp_path / "race"
    won, refused = [], []
    barrier = threading.Barrier(8)

    def contend():
        barrier.wait()
        try:
            won.append(runfolder.claim(folder))
        except runfolder.RunFolderError as err:
            refused.append(str(err))

    threads = [threading.Thread(target=contend) for _ in range(8)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert len(won) == 1 and len(refused) == 7
    won[0].release()


def test_a_stale_lock_left_by_a_dead_process_does_not_block(tmp_path):
    folder = tmp_path / "run"
    folder.mkdir()
    (folder / runfolder.LOCK).write_text("pid 999999 on elsewhere\n")  # nobody holds the flock
    runfolder.claim(folder).release()


def test_a_non_empty_folder_is_refused_and_overwrite_empties_only_a_run_folder(tmp_path):
    folder = tmp_path / "run"
    folder.mkdir()
    (folder / "log.csv").write_text("t\n0\n")
    (folder / "overview.png").write_bytes(b"old plot")
    with pytest.raises(runfolder.RunFolderError, match="exists and is not empty.*--overwrite"):
        runfolder.claim(folder)
    assert (folder / "overview.png").exists()  # nothing touched
    runfolder.claim(folder, overwrite=True).release()
    assert os.listdir(folder) == []  # the old run's plots do not survive beside a new log
    other = tmp_path / "home"
    other.mkdir()
    (other / "thesis.tex").write_text("precious")
    with pytest.raises(runfolder.RunFolderError, match="not a pneumo run folder.*refusing to empty it"):
        runfolder.claim(other, overwrite=True)
    assert (other / "thesis.tex").read_text() == "precious"


@pytest.mark.parametrize("text", ["", ".", "  "])
def test_the_current_directory_is_not_a_run_folder(text):
    with pytest.raises(runfolder.RunFolderError, match="expected a path to a run folder"):
        runfolder.check_folder_option(text)


def test_a_file_where_the_folder_should_be_is_refused(tmp_path):
    (tmp_path / "f").write_text("x")
    with pytest.raises(runfolder.RunFolderError, match="exists and is not a folder"):
        runfolder.check_folder_option(tmp_path / "f")


# ------------------------------------------------------------------------------ safe writes


def test_a_symlink_to_a_file_stays_a_symlink_and_its_target_is_replaced_whole(tmp_path):
    target = tmp_path / "target.txt"
    target.write_text("old")
    link = tmp_path / "link.txt"
    link.symlink_to(target)
    runfolder.write_text(link, "new")
    assert link.is_symlink() and os.readlink(link) == str(target)
    assert target.read_text() == "new"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["link.txt", "target.txt"]  # no temporary left


def test_a_dangling_symlink_is_refused_not_replaced(tmp_path):
    link = tmp_path / "link.mat"
    link.symlink_to(tmp_path / "missing.mat")
    with pytest.raises(runfolder.RunFolderError, match="which does not exist"):
        runfolder.write_text(link, "x")
    assert link.is_symlink() and not (tmp_path / "missing.mat").exists()


def test_a_device_is_written_through_never_replaced():
    before = os.stat("/dev/null")
    runfolder.write_text("/dev/null", "x" * 1000)
    after = os.stat("/dev/null")
    assert stat.S_ISCHR(after.st_mode) and after.st_ino == before.st_ino


def test_a_pipe_is_written_through(tmp_path):
    fifo = tmp_path / "fifo"
    os.mkfifo(fifo)
    received = []
    reader = threading.Thread(target=lambda: received.append(open(fifo, "rb").read()))
    reader.start()
    runfolder.write_bytes(fifo, b"through the pipe")
    reader.join(10)
    assert received == [b"through the pipe"] and stat.S_ISFIFO(os.stat(fifo).st_mode)


def test_a_failed_write_leaves_the_old_file_and_no_temporary(tmp_path):
    target = tmp_path / "metrics.json"
    target.write_text("old")
    with pytest.raises(ZeroDivisionError):
        with runfolder.open_output(target) as handle:
            handle.write("half")
            1 / 0  # noqa: B018 - the failure the test is about
    assert target.read_text() == "old"
    assert [p.name for p in tmp_path.iterdir()] == ["metrics.json"]


def test_strict_json_has_no_nan():
    text = runfolder.strict_json({"a": math.nan, "b": [math.inf, 1.0], "c": {"d": -math.inf}, "e": np.float64("nan")})

    def refuse(name):
        raise ValueError(name)

    assert json.loads(text, parse_constant=refuse) == {"a": None, "b": [None, 1.0], "c": {"d": None}, "e": None}


def test_paths_in_a_run_profile_are_stored_absolute(tmp_path):
    resolved = {"system": {"backend": {"name": "replay", "replay": {"run": "runs/x"}}}}
    runfolder.absolute_paths(resolved, base=tmp_path)
    assert resolved["system"]["backend"]["replay"]["run"] == str((tmp_path / "runs/x").resolve())


# -------------------------------------------------------------------- the streaming tick log


def test_the_streamed_metrics_equal_the_whole_log_metrics(run):
    log = run.result.recorder.as_arrays()
    table = np.column_stack([log[name] for name in COLUMNS])
    rise = run.prepared.trajectory.rise_end_s
    streaming = RunningMetrics(COLUMNS, rise, sse_window_s=0.15)
    for start in range(0, len(table), 37):  # odd chunks: windows and the rise cross their borders
        streaming(table[start:start + 37])
    exact = tracking_metrics(log, rise, True, sse_window_s=0.15)
    got = streaming.tracking(True)
    for key, value in exact.items():
        assert got[key] == pytest.approx(value, rel=1e-12), key
    assert exact["max_error_mm"] is not None and exact["sse_mm"] is not None
    exact_timing, got_timing = timing_metrics(log), streaming.timing()
    for key in exact_timing:
        assert got_timing[key]["max"] == exact_timing[key]["max"]
        column = log["compute_us" if key == "timing_us" else key]
        samples = column[np.isfinite(column)]
        for q, percent in (("median", 50), ("p99", 99)):
            # Bins are 0.23 % wide and numpy interpolates between the two samples around the
            # quantile, which on a loaded machine may lie far apart: the streamed value must fall
            # between those two samples, give or take one bin.
            low = float(np.percentile(samples, percent, method="lower"))
            high = float(np.percentile(samples, percent, method="higher"))
            assert low * (1 - 5e-3) - 1e-3 <= got_timing[key][q] <= high * (1 + 5e-3) + 1e-3, (key, q, low, high)


def test_the_streamed_metrics_use_the_measured_position_when_the_true_one_is_unknown(run):
    log = run.result.recorder.as_arrays()
    log["y_true"] = log["y_true"].copy()
    log["y_true"][5] = math.nan
    table = np.column_stack([log[name] for name in COLUMNS])
    streaming = RunningMetrics(COLUMNS, 0.5)
    streaming(table[:600])
    streaming(table[600:])
    assert streaming.tracking(False)["rmse_mm"] == pytest.approx(tracking_metrics(log, 0.5, False)["rmse_mm"], rel=1e-12)


def test_a_long_log_is_not_kept_in_memory_and_reads_back_from_the_file(tmp_path):
    seen = []
    recorder = Recorder(tmp_path / "log.csv", flush_every=7, on_chunk=lambda table: seen.append(len(table)), keep_ticks=50)
    rows = [tuple(float(k * 100 + i) for i in range(len(COLUMNS))) for k in range(120)]
    for row in rows:
        recorder.append(row)
    assert recorder.latest("y") == rows[-1][COLUMNS.index("y")]
    recorder.close()
    assert not recorder.in_memory and sum(seen) == 120 and recorder.written == 120
    log = recorder.as_arrays()
    assert np.array_equal(log["t"], [r[0] for r in rows])
    short = Recorder(tmp_path / "short.csv", keep_ticks=500)
    for row in rows:
        short.append(row)
    short.close()
    assert short.in_memory and np.array_equal(short.as_arrays()["late_us"], [r[-1] for r in rows])


def test_a_failed_log_write_is_raised_once_and_kept_for_the_caller(tmp_path, monkeypatch):
    """A full disk: the flush that fails raises LogWriteError once (the loop stops in the safe
    state); later rows are dropped without raising, and the error stays for the caller."""
    import errno

    from pneumo_cli import recorder as recording
    from pneumo_cli.recorder import LogWriteError

    rec = Recorder(tmp_path / "log.csv", flush_every=2)

    def full(_fd, _data):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(recording.os, "write", full)
    rec.append(tuple(0.0 for _ in COLUMNS))
    with pytest.raises(LogWriteError, match="log.csv: cannot write the tick log: No space left on device after 0 ticks"):
        rec.append(tuple(1.0 for _ in COLUMNS))
    for k in range(2, 5):
        rec.append(tuple(float(k) for _ in COLUMNS))  # does not raise again
    rec.close()
    assert rec.error is not None and rec.error.errno == errno.ENOSPC and rec.count == 5 and rec.written == 0


# -------------------------------------------------------------------------- strict reading


def _log_text(rows: int = 30) -> str:
    lines = [",".join(COLUMNS)]
    for k in range(rows):
        lines.append(",".join(f"{k / 1000 + i:.6g}" for i in range(len(COLUMNS))))
    return "\n".join(lines) + "\n"


def test_a_malformed_row_in_the_middle_is_an_error_naming_the_line(tmp_path):
    lines = _log_text().splitlines(keepends=True)
    lines[12] = lines[12].replace(",", ",oops,", 1)[: -len(",oops")] + "\n"
    path = tmp_path / "log.csv"
    path.write_text("".join(lines))
    with pytest.raises(LogError, match=r"log.csv: line 13: "):
        read_csv(path)
    lines = _log_text().splitlines(keepends=True)
    lines[20] = "1,2,abc" + ",0" * (len(COLUMNS) - 3) + "\n"
    path.write_text("".join(lines))
    with pytest.raises(LogError, match=r"line 21: field 3 is 'abc', expected a number"):
        read_csv(path)


def test_only_a_last_line_cut_short_by_a_crash_is_dropped(tmp_path):
    path = tmp_path / "log.csv"
    path.write_text(_log_text(30) + "0.5,1,2")
    assert len(read_csv(path)["t"]) == 30


@pytest.mark.parametrize("content,needle", [
    (b"", "empty; expected a CSV header"),
    (b"\xff\xfe\x00garbage\x00" * 50, "not text"),
    (b"a,b,c\n1,2,3\n", "no column 't'"),
    (b"t,t\n1,2\n", "appears twice"),
    (b"\0" * 100_000, "header longer than 64 kB"),
])
def test_a_file_that_is_not_a_tick_log_is_one_clear_error(tmp_path, content, needle):
    path = tmp_path / "log.csv"
    path.write_bytes(content)
    with pytest.raises(LogError, match=needle):
        read_csv(path)


def test_chunks_cover_the_whole_log_in_order(tmp_path):
    path = tmp_path / "log.csv"
    path.write_text(_log_text(1003))
    sizes = [len(table) for _, table in iter_csv(path, rows=100)]
    assert sum(sizes) == 1003 and max(sizes) == 100
    decimated = read_decimated(path, max_points=100)
    assert 90 <= len(decimated["t"]) <= 104 and np.all(np.diff(decimated["t"]) > 0)


def test_load_run_reports_bad_run_folders_in_one_line(tmp_path, run):
    with pytest.raises(runfolder.RunFolderError, match="no such run folder"):
        runfolder.load_run(tmp_path / "nope")
    (tmp_path / "empty").mkdir()
    with pytest.raises(runfolder.RunFolderError, match=r"not a run folder \(no profile.yaml\)"):
        runfolder.load_run(tmp_path / "empty")
    loaded = runfolder.load_run(run.folder)
    assert loaded.settings["controller"] == "backstepping" and loaded.metrics["ticks"] == 1200
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "profile.yaml").write_text((run.folder / "profile.yaml").read_text())
    (bad / "metrics.json").write_text('{"rmse_mm": ')
    with pytest.raises(runfolder.RunFolderError, match="metrics.json: not valid JSON: line 1"):
        runfolder.load_run(bad, need_log=False)


# --------------------------------------------------------------------------------- exports


def test_the_mat_built_from_the_csv_equals_scipys_of_the_same_data(tmp_path, run):
    log_path = run.folder / "log.csv"
    log = read_csv(log_path)
    ours = tmp_path / "ours.mat"
    rows = export.write_mat_from_csv(ours, log_path)
    reference = tmp_path / "scipy.mat"
    savemat(reference, {name: log[name] for name in COLUMNS}, oned_as="column")
    a, b = loadmat(ours), loadmat(reference)
    assert rows == 1200
    for name in COLUMNS:
        assert a[name].shape == (1200, 1) and np.array_equal(a[name], b[name], equal_nan=True), name
    assert [str(u).strip() for u in a["units"]][:2] == ["t [s]", "y_ref [m]"]


def test_a_mat_into_a_pipe_is_complete(tmp_path, run):
    fifo = tmp_path / "fifo"
    os.mkfifo(fifo)
    received = []
    reader = threading.Thread(target=lambda: received.append(open(fifo, "rb").read()))
    reader.start()
    export.write_mat_from_csv(fifo, run.folder / "log.csv")
    reader.join(30)
    (tmp_path / "got.mat").write_bytes(received[0])
    assert loadmat(tmp_path / "got.mat")["t"].shape == (1200, 1)


def test_an_export_of_a_bad_log_writes_nothing(tmp_path):
    bad = tmp_path / "log.csv"
    bad.write_text(_log_text(10) + "1,2\n" + _log_text(3).split("\n", 1)[1])
    target = tmp_path / "out.mat"
    with pytest.raises(LogError, match="line 12"):
        export.write_mat_from_csv(target, bad)
    with pytest.raises(LogError, match="line 12"):
        export.write_csv_from_csv(tmp_path / "out.csv", bad)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["log.csv"]


def test_without_flock_the_claim_is_create_only(tmp_path, monkeypatch):
    """On a file system where flock fails (ENOLCK, some network mounts) a second writer is still refused."""
    import errno
    import fcntl

    def no_locks(fd, operation):
        raise OSError(errno.ENOLCK, "No locks available")

    monkeypatch.setattr(fcntl, "flock", no_locks)
    folder = tmp_path / "run"
    first = runfolder.claim(folder)
    (folder / runfolder.LOCK).stat()
    with pytest.raises(runfolder.RunFolderError, match="in use by another pneumo process"):
        runfolder.claim(folder)
    first.release()
    runfolder.claim(folder).release()
