"""The demo's readiness waiting (no processes, no clocks: fakes) and the mock's start trigger."""

import numpy as np
import pytest

from deformable_haptics_ros.demo import (
    BRIDGE_READY,
    SIM_COMPILING,
    SIM_READY,
    LogWatch,
    NodeNotReady,
    Phase,
    Watched,
    wait_for_phases,
)
from fake_clock import FakeClock
from haptic_bridge.mock import MockDevice, Scenario, ScenarioConfig


class FakeProcess:
    """poll() answers None until ``exit_after`` polls, then the exit code."""

    def __init__(self, exit_after=None, code=1):
        self.polls = 0
        self.exit_after = exit_after
        self.code = code

    def poll(self):
        self.polls += 1
        if self.exit_after is not None and self.polls > self.exit_after:
            return self.code
        return None


def _nodes(tmp_path, sim_proc, bridge_proc):
    sim = Watched('simulator', sim_proc, LogWatch(str(tmp_path / 'simulator.log')))
    bridge = Watched('haptic_bridge', bridge_proc, LogWatch(str(tmp_path / 'bridge.log')))
    return sim, bridge


def _not_ready_message(phases, nodes, clock, *, deadline):
    """What NodeNotReady says when wait_for_phases gives up (``clock`` moves as it sleeps)."""
    with pytest.raises(NodeNotReady) as info:
        wait_for_phases(
            phases, nodes, deadline=deadline, report=lambda _: None, clock=clock, sleep=clock.sleep
        )
    return str(info.value)


def test_log_watch_sees_lines_appended_later_and_a_missing_file_is_empty(tmp_path):
    watch = LogWatch(str(tmp_path / 'node.log'))
    assert not watch.seen(SIM_READY)
    with open(watch.path, 'a') as fh:
        fh.write('[INFO] [1.0] [simulator]: compiling kernels (numba cache /x)\n')
    assert watch.seen(SIM_COMPILING) and not watch.seen(SIM_READY)
    with open(watch.path, 'a') as fh:
        fh.write('[INFO] [2.0] [simulator]: ready: kernels compiled in 1.0 s\n')
    assert watch.seen(SIM_READY)
    assert watch.tail(1).endswith('kernels compiled in 1.0 s')


def test_phases_are_reported_as_they_happen_in_any_order(tmp_path):
    sim, bridge = _nodes(tmp_path, FakeProcess(), FakeProcess())
    clock = FakeClock()
    (tmp_path / 'bridge.log').write_text(
        "[INFO] [haptic_bridge]: device 'mock Touch' open (mock)\n"
    )

    def sim_log_grows():
        # The simulator's lines appear while the demo waits (after a few polls).
        if clock.t > 0.25:
            (tmp_path / 'simulator.log').write_text(
                '[simulator]: compiling kernels\n[simulator]: ready: kernels compiled in 9 s\n'
            )

    seen = []
    phases = [
        Phase('simulator: ready', sim, lambda: (sim_log_grows(), sim.log.seen(SIM_READY))[1]),
        Phase('haptic_bridge: ready', bridge, lambda: bridge.log.seen(BRIDGE_READY)),
    ]
    wait_for_phases(
        phases, [sim, bridge], deadline=100.0, report=seen.append, clock=clock, sleep=clock.sleep
    )
    assert seen == ['haptic_bridge: ready', 'simulator: ready']


def test_a_node_that_exits_early_is_named_with_its_exit_code_and_log(tmp_path):
    sim, bridge = _nodes(tmp_path, FakeProcess(exit_after=2, code=1), FakeProcess())
    (tmp_path / 'simulator.log').write_text('simulator: parameter "mesh": no such file\n')
    message = _not_ready_message(
        [Phase('simulator: ready', sim, lambda: sim.log.seen(SIM_READY))],
        [sim, bridge],
        FakeClock(),
        deadline=100.0,
    )
    assert 'simulator exited with code 1' in message
    assert str(tmp_path / 'simulator.log') in message
    assert 'no such file' in message  # the log's tail says why


def test_the_deadline_names_the_node_still_awaited_and_its_log(tmp_path):
    sim, bridge = _nodes(tmp_path, FakeProcess(), FakeProcess())
    clock = FakeClock()
    phases = [
        Phase('simulator: ready', sim, lambda: True),
        Phase('haptic_bridge: ready', bridge, lambda: False),
    ]
    message = _not_ready_message(phases, [sim, bridge], clock, deadline=5.0)
    assert message.startswith('haptic_bridge not there in time')
    assert str(tmp_path / 'bridge.log') in message
    assert clock.t >= 5.0


def _started_press(clock, **options):
    """A mock press from 6 cm down 2 cm at 1 cm/s after 1 s, started on ``clock``."""
    config = ScenarioConfig(
        kind=Scenario.PRESS,
        point=(0.0, 0.0, 0.06),
        depth_m=0.02,
        speed_m_per_s=0.01,
        start_delay_s=1.0,
        **options,
    )
    device = MockDevice(config, clock=clock)
    device.start()
    return device


def test_mock_press_holds_its_start_until_the_first_reply():
    clock = FakeClock()
    device = _started_press(clock, start_on_reply=True)
    clock.t = 60.0  # a slow simulator start: the press would be long over
    assert device.waiting_for_reply
    np.testing.assert_array_equal(device.read().position, [0.0, 0.0, 0.06])
    device.on_first_reply()
    assert not device.waiting_for_reply
    clock.t = 62.0  # 1 s delay, then 1 s at 1 cm/s
    np.testing.assert_allclose(device.read().position, [0.0, 0.0, 0.05], atol=1e-12)
    device.on_first_reply()  # later replies change nothing
    np.testing.assert_allclose(device.read().position, [0.0, 0.0, 0.05], atol=1e-12)


def test_mock_press_without_the_trigger_runs_on_the_clock():
    clock = FakeClock()
    device = _started_press(clock)
    assert not device.waiting_for_reply
    clock.t = 2.0
    np.testing.assert_allclose(device.read().position, [0.0, 0.0, 0.05], atol=1e-12)
