"""What both stages share as `job.Stage`s: an Adam optimizer over the stage's own parameters
and a MotionRefiner, the learning-rate factor the Job lowers after a non-finite step, the
loss history and the optimizer time, all kept in checkpoints, and the end of every step."""

from __future__ import annotations

import time

import torch


class OptimizedStage:
    """Base of TemplateStage and DetailStage. A subclass sets `refiner`, `optimizer`,
    `lr_factor`, `losses` (LossHistory) and `timings` (with "optimize_s") in its __init__
    and adds what else it keeps with `_own_state` / `_load_own_state`."""

    def reduce_learning_rate(self, factor: float) -> None:
        self.lr_factor *= factor

    def _take_step(self, total: torch.Tensor, terms: dict[str, torch.Tensor],
                   started: float) -> dict[str, float]:
        """One Adam step on `total` (none when it is not finite: the Job then lowers the
        learning rates), the step's losses recorded and returned as floats, and the time
        since `started` (perf_counter) added to the optimizer time."""
        self.optimizer.zero_grad(set_to_none=True)
        if torch.isfinite(total):
            total.backward()
            self.optimizer.step()
            self._after_step()
        out = {"total": float(total.detach())}
        out.update({k: float(v.detach()) for k, v in terms.items()})
        self.losses.append(out)
        self.timings["optimize_s"] += time.perf_counter() - started
        return out

    def _after_step(self) -> None:
        """What follows an optimizer step (a projection of the parameters); nothing here."""

    def state_dict(self) -> dict:
        return {**self._own_state(),
                "refiner": {k: v.detach().clone() for k, v in self.refiner.named_parameters()},
                "optimizer": self.optimizer.state_dict(),
                "lr_factor": self.lr_factor,
                "history": self.losses.state(),
                "optimize_s": self.timings["optimize_s"]}

    def load_state_dict(self, state: dict) -> None:
        self._load_own_state(state)
        with torch.no_grad():
            for name, param in self.refiner.named_parameters():
                param.copy_(state["refiner"][name])
        self.optimizer.load_state_dict(state["optimizer"])
        self.lr_factor = float(state["lr_factor"])
        self.losses.load(state["history"])
        self.timings["optimize_s"] = float(state["optimize_s"])

    def _own_state(self) -> dict:
        raise NotImplementedError

    def _load_own_state(self, state: dict) -> None:
        raise NotImplementedError
