"""The Job runner: events, cancel, checkpoints, resume, failures."""

import threading
from pathlib import Path

import pytest
import torch

from d3human_addon.core.errors import OptimizationError
from d3human_addon.core.recon.job import Job


class LineFit:
    """A real (small) stochastic optimization: fit y = a x + b from random minibatches."""

    name = "fit"

    def __init__(self, total_steps=60, nan_steps=(), gate=None):
        self.total_steps = total_steps
        self.nan_steps = set(nan_steps)
        self.gate = gate  # lets a test hold the worker at a given step
        self.params = torch.zeros(2, requires_grad=True)
        self.optimizer = torch.optim.Adam([self.params], lr=0.1)
        self.generator = torch.Generator().manual_seed(0)
        self.lr_reductions = 0

    def step(self, index):
        if self.gate is not None:
            self.gate(index)
        x = torch.rand(16, generator=self.generator)
        y = 3.0 * x - 1.0
        loss = ((self.params[0] * x + self.params[1] - y) ** 2).mean()
        if index in self.nan_steps:
            return {"fit": float("nan")}
        self.optimizer.zero_grad()
        loss.backward()
        self.optimizer.step()
        return {"fit": loss.item()}

    def reduce_learning_rate(self, factor):
        self.lr_reductions += 1
        for group in self.optimizer.param_groups:
            group["lr"] *= factor

    def state_dict(self):
        return {"params": self.params.detach().clone(),
                "optimizer": self.optimizer.state_dict(),
                "generator": self.generator.get_state()}

    def load_state_dict(self, state):
        with torch.no_grad():
            self.params.copy_(state["params"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.generator.set_state(state["generator"])

    def finish(self, result_dir, emit):
        torch.save(self.params.detach(), Path(result_dir) / "params.pt")


def test_events_are_monotone_and_end_with_done(tmp_path):
    job = Job(tmp_path, [("fit", LineFit)])
    job.run()
    events = job.drain()
    steps = [e.step for e in events if e.kind == "progress"]
    assert steps == list(range(1, 61))
    assert all(e.eta_s is not None and e.eta_s >= 0 for e in events if e.kind == "progress")
    assert events[-1].kind == "done" and events[-1].path == str(tmp_path)
    params = torch.load(tmp_path / "params.pt")
    assert torch.allclose(params, torch.tensor([3.0, -1.0]), atol=0.3)


def test_cancel_stops_within_one_step_and_resume_matches(tmp_path):
    reference = tmp_path / "reference"
    Job(reference, [("fit", LineFit)]).run()

    at_step_20 = threading.Event()
    release = threading.Event()
    steps_after_cancel = []

    def gate(index):
        if index == 20:
            at_step_20.set()
            release.wait(10)
        elif at_step_20.is_set():
            steps_after_cancel.append(index)

    resumed = tmp_path / "resumed"
    job = Job(resumed, [("fit", lambda: LineFit(gate=gate))], checkpoint_every=7)
    job.start()
    assert at_step_20.wait(10)
    job.cancel()
    release.set()
    assert job.wait(10)
    kinds = [e.kind for e in job.drain()]
    assert kinds[-1] == "cancelled"
    assert steps_after_cancel == []  # the step in flight finished, no further step ran
    assert (resumed / "checkpoint_fit.pt").exists()

    Job(resumed, [("fit", LineFit)], checkpoint_every=7).run()
    assert not (resumed / "checkpoint_fit.pt").exists()
    assert torch.equal(torch.load(resumed / "params.pt"), torch.load(reference / "params.pt"))


def test_finished_stage_is_skipped_on_resume(tmp_path):
    Job(tmp_path, [("fit", LineFit)]).run()
    built = []
    job = Job(tmp_path, [("fit", lambda: built.append(1) or LineFit())])
    job.run()
    assert built == []
    assert any(e.kind == "stage_done" and e.message == "already done" for e in job.drain())


def test_isolated_nan_is_skipped_with_lower_learning_rate(tmp_path):
    stages = []

    def factory():
        stages.append(LineFit(nan_steps={5, 30}))
        return stages[-1]

    job = Job(tmp_path, [("fit", factory)])
    job.run()
    assert stages[0].lr_reductions == 2
    assert job.drain()[-1].kind == "done"


def test_persistent_nan_gives_a_clear_error_event(tmp_path):
    job = Job(tmp_path, [("fit", lambda: LineFit(nan_steps=range(10, 60)))], max_bad_steps=3)
    job.start()
    assert job.wait(10)
    events = job.drain()
    assert events[-1].kind == "error"
    assert "not finite" in events[-1].message and "step 13" in events[-1].message
    assert isinstance(job.error, OptimizationError)
    with pytest.raises(OptimizationError):
        Job(tmp_path / "again", [("fit", lambda: LineFit(nan_steps=range(60)))],
            max_bad_steps=3).run()


def test_crash_in_stage_becomes_error_event_with_traceback(tmp_path):
    def broken():
        raise ValueError("boom")

    job = Job(tmp_path, [("fit", broken)])
    job.start()
    job.wait(10)
    event = job.drain()[-1]
    assert event.kind == "error" and "boom" in event.message and "Traceback" in event.message
