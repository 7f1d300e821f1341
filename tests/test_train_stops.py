"""train.py's stops: the time limit and signals end a run after a completed iteration with its
checkpoint, then close the log writer; a second signal stops at once."""

import os
import signal

import pytest
import torch
from rsl_rl.utils.log_writer import LogWriter

import train
from gimwarp.logger import DeviceLogger
from tests.tiny_training import on_small_grid
from tests.tiny_training import small_run_args as _args


@pytest.fixture(autouse=True)
def small_grid(monkeypatch):
    """Every run here uses a 2 x 3 grid of small tiles (the default grid takes longer to build)."""
    monkeypatch.setattr(train, "build_config", on_small_grid(train.build_config))


def test_time_limit_stops_after_the_iteration_that_passes_it(tmp_path):
    # A limit of 1 ms is passed by the first iteration: it alone runs, is saved and exported.
    final = train.main(_args(tmp_path, max_iterations=50, max_minutes=1e-3 / 60, export=True))
    ckpt = torch.load(final, weights_only=False)
    assert ckpt["iter"] == 0 and final.endswith("model_0.pt")
    assert (tmp_path / "gimloco" / "run" / "policy.onnx").is_file()
    resumed = train.main(_args(tmp_path / "c", max_iterations=2, resume=final))
    assert torch.load(resumed, weights_only=False)["iter"] == 2


def _a_minute_per_iteration(monkeypatch):
    """rsl-rl's running training time (tot_time, which checkpoints carry) counts each iteration as
    exactly one minute, whatever the CPU took."""
    from rsl_rl.utils.logger import Logger

    log = Logger.log

    def timed_log(self, *args, **kwargs):
        log(self, *args, **kwargs)
        if self.writer is not None:
            self.tot_time = 60.0 * self.timed_iterations

    monkeypatch.setattr(Logger, "log", timed_log)


def test_a_training_budget_ends_a_chunked_run_at_it(tmp_path, monkeypatch, capsys):
    """--max-total-minutes counts the run's training time across resumes: the first chunk stops
    after the iteration that reaches 2.5 minutes (iteration 2, the third minute); a resume given the
    same budget trains nothing and names the checkpoint it resumed; one given 4.5 goes on from the
    checkpoint's 3 minutes and stops after iteration 4."""
    _a_minute_per_iteration(monkeypatch)
    first = train.main(_args(tmp_path / "a", max_iterations=50, max_total_minutes=2.5))
    ckpt = torch.load(first, weights_only=False)
    assert ckpt["iter"] == 2 and ckpt["logger_totals"]["tot_time"] == 180.0
    out = capsys.readouterr().out
    assert "Training budget of 2.5 min reached after iteration 2" in out
    # after iteration 0: 1.5 minutes left at a minute each, so 2 more, ending with iteration 2
    assert "ETA (training budget): 0:02:00, after iteration ~2 of the 2.5 min budget" in out

    # spent: nothing built or written for the new folder; the resumed checkpoint is exported, in
    # case the chunk that reached the budget was stopped before its export
    again = train.main(
        _args(tmp_path / "b", max_iterations=50, max_total_minutes=2.5, resume=first, export=True)
    )
    assert again == first
    assert "already reached (3.00 min after iteration 2): nothing to train" in capsys.readouterr().out
    assert not (tmp_path / "b").exists()
    assert (tmp_path / "a" / "gimloco" / "run" / "policy.onnx").is_file()

    more = train.main(_args(tmp_path / "c", max_iterations=50, max_total_minutes=4.5, resume=first))
    ckpt = torch.load(more, weights_only=False)
    assert ckpt["iter"] == 4 and ckpt["logger_totals"]["tot_time"] == 300.0

    # a checkpoint without the running total (saved before checkpoints carried one) cannot say
    # what is spent: refused, by the flag's name, before any work
    older = tmp_path / "older.pt"
    saved = torch.load(first, weights_only=False)
    del saved["logger_totals"]
    torch.save(saved, older)
    with pytest.raises(ValueError, match="--max-total-minutes"):
        train.main(_args(tmp_path / "d", max_total_minutes=4.5, resume=str(older)))


class _ClosingWriter(LogWriter):
    """An uploading writer like rsl-rl's W&B one, which takes nothing once closed; a bare LogWriter
    (no flush: rsl-rl's own writers are SummaryWriters as well, `_FlushingWriter`)."""

    calls: list[str] = []

    def __init__(self, log_dir):
        self.closed = False

    def _call(self, name):
        assert not self.closed, f"{name} after the writer was closed"
        _ClosingWriter.calls.append(name)

    def add_scalar(self, tag, scalar_value, global_step):
        self._call("add_scalar")

    def save_model(self, model_path, it):
        self._call(f"save_model {model_path.rsplit('/', 1)[-1]}")

    def stop(self):
        self._call("stop")
        self.closed = True

    def abort(self):
        self._call("abort")
        self.closed = True


class _FlushingWriter(_ClosingWriter):
    def flush(self):
        self._call("flush")


def _install(monkeypatch, writer_class):
    def init_writer(self):
        self.writer = writer_class(self.log_dir)

    monkeypatch.setattr(DeviceLogger, "init_logging_writer", init_writer)
    _ClosingWriter.calls = []


@pytest.mark.parametrize("writer_class", [_ClosingWriter, _FlushingWriter])
@pytest.mark.parametrize("how", ["time limit", "signal"])
def test_a_planned_stop_uploads_its_last_checkpoint_then_closes_the_writer(
    tmp_path, monkeypatch, how, writer_class
):
    """rsl-rl closes the writer as aborted when `learn` is left by an exception, before the stop's
    checkpoint was saved: W&B would take no upload then (and has no flush). The last save comes
    first; the time limit closes the run as finished, a signal as interrupted."""

    _install(monkeypatch, writer_class)
    if how == "time limit":
        train.main(_args(tmp_path, max_iterations=50, max_minutes=1e-3 / 60))
        last, close = "model_0.pt", "stop"
    else:
        _signal_during(monkeypatch, tmp_path / "gimloco" / "run", iteration=1, step=3)
        with pytest.raises(KeyboardInterrupt):
            train.main(_args(tmp_path, max_iterations=50))
        last, close = "model_1.pt", "abort"
    calls = [c for c in _ClosingWriter.calls if c not in ("add_scalar", "flush")]
    assert calls[-2:] == [f"save_model {last}", close]
    assert calls.count("stop") + calls.count("abort") == 1
    if writer_class is _FlushingWriter:  # flushed after the last save, before closing
        assert _ClosingWriter.calls[-2:] == ["flush", close]


def test_a_second_signal_while_the_writer_closes_names_the_saved_checkpoint(tmp_path, monkeypatch, capsys):
    """W&B's close waits on its uploads, after the stop's checkpoint: a second Ctrl-C there stops
    at once, and the messages say the checkpoint is saved (not "nothing saved")."""

    class SignalledWhileClosing(_ClosingWriter):
        def abort(self):
            os.kill(os.getpid(), signal.SIGTERM)
            super().abort()

    _install(monkeypatch, SignalledWhileClosing)
    run = tmp_path / "gimloco" / "run"
    _signal_during(monkeypatch, run, iteration=1, step=3)
    with pytest.raises(KeyboardInterrupt, match=r"again: stopped closing the log writer, .*model_1.pt saved"):
        train.main(_args(tmp_path, max_iterations=50))
    assert torch.load(run / "model_1.pt", weights_only=False)["iter"] == 1
    err = capsys.readouterr().err
    assert f"Interrupted: saved {run / 'model_1.pt'}" in err and "no checkpoint written" not in err


def test_the_writer_closes_when_a_planned_stop_is_cut_short(tmp_path, monkeypatch):
    """A second signal inside rsl-rl's own exception handler, before the stop's save: the run ends
    at once, and the writer rsl-rl left open for that save is closed, as interrupted."""
    real_abort = DeviceLogger.abort_logging_writer
    interrupted = []

    def abort_once_interrupted(self):
        if self.defer_abort and not interrupted:  # rsl-rl's call on the way out of learn
            interrupted.append(True)
            raise KeyboardInterrupt("signal 15 again")
        real_abort(self)

    monkeypatch.setattr(DeviceLogger, "abort_logging_writer", abort_once_interrupted)
    _install(monkeypatch, _ClosingWriter)
    with pytest.raises(KeyboardInterrupt, match="again"):
        train.main(_args(tmp_path, max_iterations=50, max_minutes=1e-3 / 60))
    assert interrupted and _ClosingWriter.calls[-1] == "abort"
    assert not list((tmp_path / "gimloco" / "run").glob("*.pt"))  # iteration 0 had no save yet


def test_time_limit_eta():
    from gimwarp.runner import time_limit_eta

    # 3 iterations in 30 s, 60 s limit: 3 more end past it, after iteration 2 + 3 = 5 of 0..49
    assert time_limit_eta(30.0, 3, 60.0, 2, 49) == (30.0, 5)
    # 24 s left at 9 s each: the one that ends past the limit is the third
    assert time_limit_eta(36.0, 4, 60.0, 3, 49) == pytest.approx((27.0, 6))
    assert time_limit_eta(59.9, 1, 60.0, 0, 49) == (59.9, 1)  # at least one more
    assert time_limit_eta(30.0, 3, 60.0, 2, 5) is None  # the iteration limit comes first
    assert time_limit_eta(30.0, 3, 600.0, 2, 49) is None


def test_a_time_limited_run_prints_its_eta(tmp_path, monkeypatch, capsys):
    import gimwarp.runner

    calls = []

    def eta(*a):
        calls.append(a)
        return 12.0, 7

    monkeypatch.setattr(gimwarp.runner, "time_limit_eta", eta)
    train.main(_args(tmp_path, max_iterations=2, max_minutes=60.0))
    assert "ETA (time limit): 0:00:12, after iteration ~7 of the 60 min limit" in capsys.readouterr().out
    # (elapsed, done, limit, it, last_it) after iterations 0 and 1 of 0..1
    assert [(c[1], c[2], c[3], c[4]) for c in calls] == [(1, 3600.0, 0, 1), (2, 3600.0, 1, 1)]


def _signal_during(monkeypatch, run, iteration, step, times=1):
    """Send SIGTERM `times` from inside env.step number `step` of `iteration` (6 steps each); returns
    a dict that gets the bytes of model_0.pt as they were at that moment."""
    import signal

    from gimwarp.env import Go2Env

    seen = {"steps": 0}
    env_step = Go2Env.step

    def step_and_signal(self, actions):
        out = env_step(self, actions)
        seen["steps"] += 1
        if seen["steps"] == 6 * iteration + step:
            seen["model_0"] = (run / "model_0.pt").read_bytes()
            for _ in range(times):
                os.kill(os.getpid(), signal.SIGTERM)
        return out

    monkeypatch.setattr(Go2Env, "step", step_and_signal)
    return seen


def test_a_signal_mid_iteration_stops_after_it_with_a_clean_checkpoint(tmp_path, monkeypatch):
    """SIGTERM (a scheduler's pre-emption; Ctrl-C alike) in the middle of iteration 1 lets that
    iteration finish, saves it as model_1.pt, leaves model_0.pt as it was, restores the handlers,
    and the checkpoint resumes at iteration 2."""

    run = tmp_path / "gimloco" / "run"
    seen = _signal_during(monkeypatch, run, iteration=1, step=3)
    handlers = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    with pytest.raises(KeyboardInterrupt):
        train.main(_args(tmp_path, max_iterations=50))
    assert {s: signal.getsignal(s) for s in handlers} == handlers
    assert (run / "model_0.pt").read_bytes() == seen["model_0"]
    assert sorted(p.name for p in run.glob("model_*.pt")) == ["model_0.pt", "model_1.pt"]
    ckpt = torch.load(run / "model_1.pt", weights_only=False)
    assert ckpt["iter"] == 1 and seen["steps"] == 12  # the whole of iteration 1, nothing after
    monkeypatch.undo()
    resumed = train.main(_args(tmp_path / "c", max_iterations=1, resume=str(run / "model_1.pt")))
    assert torch.load(resumed, weights_only=False)["iter"] == 2


def test_a_second_signal_stops_at_once_without_a_checkpoint(tmp_path, monkeypatch):
    run = tmp_path / "gimloco" / "run"
    seen = _signal_during(monkeypatch, run, iteration=1, step=3, times=2)
    with pytest.raises(KeyboardInterrupt, match="again"):
        train.main(_args(tmp_path, max_iterations=50))
    assert seen["steps"] == 9
    assert sorted(p.name for p in run.glob("*.pt")) == ["model_0.pt"]  # no temporary file either
    assert (run / "model_0.pt").read_bytes() == seen["model_0"]
