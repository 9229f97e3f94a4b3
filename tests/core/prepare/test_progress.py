"""Progress of a long prepare: the estimate of the time left and the command line's lines."""

import pytest

from d3human_addon.commands import prepare as prepare_command
from d3human_addon.core.prepare import progress as P


class Clock:
    def __init__(self):
        self.now = 1000.0

    def __call__(self):
        return self.now


@pytest.fixture
def clock(monkeypatch):
    clock = Clock()
    monkeypatch.setattr(P.time, "monotonic", clock)
    return clock


def test_eta_is_the_time_left_at_the_rate_so_far(clock):
    eta = P.Eta()
    clock.now += 60
    assert eta(0.01) is None                       # too early to say
    assert eta(0.25) == pytest.approx(180.0)       # a quarter in a minute: three more
    assert eta(1.0) == 0.0


def test_durations_read_as_a_person_would_say_them():
    assert P.duration(44.6) == "45 s"
    assert P.duration(185) == "3 min 05 s"
    assert P.duration(3725) == "1 h 02 min"


def test_command_line_reports_a_long_stage_every_few_seconds(clock, capsys):
    report = prepare_command._progress(quiet=False)
    report("detect", 0, 300, 0.02, "")
    clock.now += 1
    report("detect", 10, 300, 0.05, "")            # same stage, a second later: no line
    clock.now += prepare_command.LINE_EVERY_S
    report("detect", 150, 300, 0.25, "")
    report("detect", 300, 300, 0.30, "")           # a stage's end always prints
    lines = capsys.readouterr().err.splitlines()
    assert len(lines) == 3
    assert lines[0].startswith("[  2%] detect 0/300 (0 s")
    # 6 s for a quarter of the job: 18 s left.
    assert lines[1] == "[ 25%] detect 150/300 (6 s, about 18 s left)"
    assert prepare_command._progress(quiet=True) is None
