"""The servo loop with the mock device: injected clock tick by tick, then the real runners."""

import math
import time

import numpy as np
import pytest

from haptic_bridge.device import DeviceFault
from haptic_bridge.factory import DeviceSpec
from haptic_bridge.mock import MockDevice, ScenarioConfig
from haptic_bridge.servo_core import ServoConfig
from haptic_bridge.servo_health import HealthLevel, run_summary, servo_health, start_report
from haptic_bridge.servo_loop import ServoLoop, ServoOutput, interval_stats
from haptic_bridge.servo_runners import ServoProcess, ServoThread
from haptic_bridge.shared import SeqlockBlock, ServoShared, ServoState

T = 1e-3


class FakeClock:
    def __init__(self, t=50.0):
        self.t = t

    def __call__(self):
        return self.t

    def sleep(self, dt):
        self.t += dt


def _loop(config=None, scenario=None, **mock_kwargs):
    clock = FakeClock()
    dev = MockDevice(scenario or ScenarioConfig(kind='hold'), clock=clock, **mock_kwargs)
    shared = ServoShared(ring_size=4096)
    loop = ServoLoop(dev, config or ServoConfig(), shared, clock=clock, sleep=clock.sleep)
    loop.open()
    return loop, dev, shared, clock


def _step(loop, shared, clock, proxy=None):
    clock.t += T
    if proxy is not None:
        shared.proxy.write(np.array([*proxy, clock.t, 0.0]))
    return loop.tick()


def test_loop_renders_coupling_clamped_to_device_continuous_force():
    cfg = ServoConfig(stiffness_n_per_m=300.0, damping_ns_per_m=0.0, ramp_time_s=0.05)
    loop, dev, shared, clock = _loop(cfg)
    for _ in range(200):
        f = _step(loop, shared, clock, proxy=(0.0, 0.0, 0.002))  # 0.6 N up
    np.testing.assert_allclose(f, [0.0, 0.0, 0.6])
    np.testing.assert_allclose(dev.last_force, [0.0, 0.0, 0.6])
    for _ in range(100):
        f = _step(loop, shared, clock, proxy=(0.0, 0.0, 0.01))  # 3 N asked, clamp 0.88 N
    assert np.linalg.norm(f) == pytest.approx(0.88)
    rec = dev.recorded_forces()
    assert rec.shape[0] == 300 and np.all(np.linalg.norm(rec[:, 1:], axis=1) <= 0.88 + 1e-12)
    out = ServoLoopOutput(shared)
    assert out.clamp_active and out.tick_count == 300


def ServoLoopOutput(shared):
    buf = np.zeros(shared.output.n)
    assert shared.output.read(buf)
    return ServoOutput.from_slots(buf)


def test_loop_stale_proxy_ramps_force_to_zero_within_timeout_plus_ramp():
    cfg = ServoConfig(
        stiffness_n_per_m=200.0, damping_ns_per_m=0.0, ramp_time_s=0.1, input_timeout_s=0.05
    )
    loop, dev, shared, clock = _loop(cfg)
    for _ in range(300):
        _step(loop, shared, clock, proxy=(0.002, 0.0, 0.0))
    t_last = clock.t
    forces, times = [], []
    for _ in range(400):
        forces.append(_step(loop, shared, clock))
        times.append(clock.t)
    forces, times = np.array(forces), np.array(times)
    assert np.linalg.norm(forces[0]) == pytest.approx(0.4)
    assert np.all(forces[times >= t_last + 0.05 + 0.1 + 1e-9] == 0.0)
    assert ServoLoopOutput(shared).stale
    # The loop keeps ticking while stale, and ramps in again on resume.
    resumed = [
        np.linalg.norm(_step(loop, shared, clock, proxy=(0.002, 0.0, 0.0))) for _ in range(150)
    ]
    assert resumed[0] < 0.4 * 2 * T / 0.1 + 1e-12 and resumed[-1] == pytest.approx(0.4)


def test_loop_nan_proxy_gives_zero_force_that_tick():
    cfg = ServoConfig(stiffness_n_per_m=200.0, damping_ns_per_m=0.0, ramp_time_s=0.05)
    loop, dev, shared, clock = _loop(cfg)
    for _ in range(100):
        _step(loop, shared, clock, proxy=(0.002, 0.0, 0.0))
    f = _step(loop, shared, clock, proxy=(math.nan, 0.0, 0.0))
    assert np.all(f == 0.0) and np.all(dev.last_force == 0.0)
    f = _step(loop, shared, clock, proxy=(0.002, 0.0, 0.0))
    assert 0.0 < np.linalg.norm(f) <= cfg.slew_rate_n_per_s * T + 1e-12


def test_loop_start_ramps_in():
    cfg = ServoConfig(
        stiffness_n_per_m=300.0, damping_ns_per_m=0.0, ramp_time_s=0.2, slew_rate_n_per_s=1000.0
    )
    loop, dev, shared, clock = _loop(cfg)
    norms = [
        np.linalg.norm(_step(loop, shared, clock, proxy=(0.0, 0.0, 0.002))) for _ in range(300)
    ]
    bound = np.minimum(1.0, (np.arange(300) + 1) * T / 0.2) * 0.6
    assert np.all(np.array(norms) <= bound + 1e-12) and norms[-1] == pytest.approx(0.6)


def test_loop_damping_opposes_motion():
    cfg = ServoConfig(stiffness_n_per_m=0.0, damping_ns_per_m=2.0, ramp_time_s=0.01)
    scen = ScenarioConfig(
        kind='poke', direction=(1.0, 0.0, 0.0), amplitude_m=0.01, frequency_hz=1.0
    )
    loop, dev, shared, clock = _loop(cfg, scen)
    for _ in range(50):
        f = _step(loop, shared, clock, proxy=(0.0, 0.0, 0.0))
    v = dev.read().velocity
    assert f[0] * v[0] < 0.0


def test_run_counts_missed_ticks_and_does_not_burst():
    loop, dev, shared, clock = _loop()
    ticks = []
    orig_sleep = clock.sleep

    def sleep(dt):
        orig_sleep(dt + (0.0035 if len(ticks) == 100 else 0.0))  # one 3.5 ms oversleep

    loop._sleep = sleep
    orig_tick = loop.tick

    def counting_tick():
        ticks.append(clock.t)
        return orig_tick()

    loop.tick = counting_tick
    loop.run(should_stop=lambda: len(ticks) >= 300)
    iv = np.diff(ticks)
    assert iv.max() == pytest.approx(0.0045)
    # Deadlines already passed are skipped, not burst through: one short interval to get
    # back onto the t0 + n T grid, then 1 ms again.
    assert np.sum(iv < 0.9 * T) == 1 and iv.min() == pytest.approx(0.5 * T)
    np.testing.assert_allclose(iv[-100:], T)
    out = ServoLoopOutput(shared)
    assert out.missed_ticks == 3 and out.gaps_over_5ms == 0
    assert shared.state is ServoState.STOPPED
    intervals, work, count = shared.recent_ticks()
    assert count == 300 and intervals.size == 300 and np.isnan(intervals[0])


def test_run_stops_and_reports_on_device_fault():
    cfg = ServoConfig(stiffness_n_per_m=200.0, damping_ns_per_m=0.0, ramp_time_s=0.01)
    loop, dev, shared, clock = _loop(cfg, fault_after_s=0.2)
    shared.proxy.write(
        np.array([0.002, 0.0, 0.0, 1e9, 0.0])
    )  # fresh for ever (receipt time in the future)
    with pytest.raises(DeviceFault) as info:
        loop.run()
    assert info.value.error_names == ('HD_DEVICE_FAULT',)
    assert shared.state is ServoState.FAULTED
    out = ServoLoopOutput(shared)
    assert out.faulted and np.all(out.force == 0.0)
    assert np.all(dev.last_force == 0.0)
    rec = dev.recorded_forces()
    assert np.any(rec[:, 1] > 0.0) and np.all(rec[-1, 1:] == 0.0)
    summary = loop.summary()
    assert summary['fault_names'] == ['HD_DEVICE_FAULT'] and summary['ticks'] > 100


def _pulled_poke(controller):
    """A stylus poking 2 mm along z at 2 Hz under a proxy held at z = 3 mm: 3/4 of a
    cycle, rising first (the spring pulls it along its motion: energy into the hand),
    ending after the downward swing (the hand's work: a credit); then 5 free-space ticks.
    The loop, its output at the end of the contact and after the free ticks.
    """
    cfg = ServoConfig(stiffness_n_per_m=200.0, damping_ns_per_m=0.0, ramp_time_s=0.01,
                      slew_rate_n_per_s=1000.0, passivity_controller=controller)
    scen = ScenarioConfig(kind='poke', direction=(0.0, 0.0, 1.0), amplitude_m=0.002,
                          frequency_hz=2.0)
    loop, dev, shared, clock = _loop(cfg, scen)
    for _ in range(375):
        _step(loop, shared, clock, proxy=(0.0, 0.0, 0.003))
    in_contact = ServoLoopOutput(shared)
    for _ in range(5):
        clock.t += T
        shared.proxy.write(np.array([*dev.read().position, clock.t, 1.0]))   # free space
        loop.tick()
    return loop, in_contact, ServoLoopOutput(shared)


def test_the_passivity_observer_and_controller_reach_output_health_and_summary():
    """The limiter's figures travel through the output block to the bridge's diagnostics
    values and into the exit summary: with the controller it acts (limited ticks, work
    removed), the contact's balance stays at or below zero and its credit is forgotten in
    free space; without it the same motion injects energy and nothing is limited.
    """
    loop, contact, out = _pulled_poke(True)
    limiter = loop.core.safety.limiter
    assert out.passivity_controller and contact.passivity_limited_count > 0
    assert contact.passivity_removed_j > 0.0 and contact.contact_energy_j < 0.0   # a credit
    assert contact.total_injected_energy_j < 0.0
    assert out.contact_energy_j == 0.0 and out.credit_forgotten_j > 0.0
    assert (out.passivity_limited_count, out.total_injected_energy_j, out.credit_forgotten_j,
            out.passivity_removed_j) == (limiter.passivity_limited_ticks,
                                         limiter.injected_energy_j, limiter.credit_forgotten_j,
                                         limiter.passivity_removed_j)
    values = servo_health(out, *shared_ticks(loop), config=loop.config,
                          device_info=loop.info()).values
    assert values['passivity_controller'] == 'True'
    assert int(values['passivity_limited_ticks']) == limiter.passivity_limited_ticks
    assert float(values['injected_energy_total_j']) == pytest.approx(
        limiter.injected_energy_j, abs=1e-5)
    assert float(values['credit_forgotten_j']) == pytest.approx(
        limiter.credit_forgotten_j, abs=1e-5)
    summary = loop.summary()
    assert summary['passivity_controller'] is True
    assert summary['passivity_limited_ticks'] == limiter.passivity_limited_ticks > 0
    assert (summary['injected_energy_j'], summary['contact_energy_j'],
            summary['credit_forgotten_j']) == (limiter.injected_energy_j, 0.0,
                                               limiter.credit_forgotten_j)
    top = run_summary(summary, {}, wall_s=1.0)
    assert top['injected_energy_j'] == limiter.injected_energy_j
    assert top['passivity_limited_ticks'] == limiter.passivity_limited_ticks
    assert 'passivity controller on' in start_report(
        loop.info(), kind='mock', mode='thread', realtime_requested=False)[0][1]

    off_loop, off_contact, off = _pulled_poke(False)
    assert not off.passivity_controller and off.passivity_limited_count == 0
    # The spring handed the rising stylus the energy the controller removed.
    assert off.passivity_removed_j == 0.0 and off_contact.total_injected_energy_j \
        - contact.total_injected_energy_j > 0.5 * contact.passivity_removed_j
    assert off_loop.summary()['passivity_limited_ticks'] == 0
    report = start_report(off_loop.info(), kind='mock', mode='thread', realtime_requested=False)
    assert 'passivity controller off' in report[0][1] and report[1][0] is HealthLevel.WARN


def shared_ticks(loop):
    intervals, work, _ = loop.shared.recent_ticks()
    return intervals, work


def test_interval_stats():
    iv = np.array([1e-3] * 98 + [3e-3, 6e-3])
    s = interval_stats(iv)
    assert (
        s['count'] == 100
        and s['median_ms'] == pytest.approx(1.0)
        and s['max_ms'] == pytest.approx(6.0)
    )
    assert s['missed_ticks'] == 2 + 5 and s['gaps_over_5ms'] == 1
    assert interval_stats([])['count'] == 0


def test_seqlock_roundtrip_and_write_in_progress():
    buf = bytearray(SeqlockBlock.nbytes(4) + 8)
    block = SeqlockBlock(buf, 8, 4)
    out = np.zeros(4)
    assert not block.read(out)  # nothing written yet
    block.write(np.array([1.0, 2.0, 3.0, 4.0]))
    assert block.read(out) and list(out) == [1.0, 2.0, 3.0, 4.0] and block.version == 1
    block._seq[0] += 1  # a writer stuck mid-write
    out[:] = 0.0
    assert not block.read(out) and np.all(out == 0.0)


def test_servo_config_validation():
    with pytest.raises(ValueError, match='feedforward_gain'):
        ServoConfig(feedforward_gain=2.0)
    with pytest.raises(ValueError, match='ramp_time_s'):
        ServoConfig(ramp_time_s=0.0)
    with pytest.raises(ValueError, match='realtime_priority'):
        ServoConfig(realtime_priority=200)
    assert ServoConfig(max_force_n=0.0).max_force_n is None


# --- real time: the runners (no timing assertions) ---------------------------


def _wait(cond, timeout=10.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if cond():
            return True
        time.sleep(0.005)
    return cond()


def test_servo_thread_with_mock_press():
    scen = ScenarioConfig(
        kind='press',
        point=(0.0, 0.0, 0.01),
        direction=(0.0, 0.0, -1.0),
        start_delay_s=0.0,
        depth_m=0.005,
        speed_m_per_s=0.05,
        hold_time_s=10.0,
    )
    runner = ServoThread(
        MockDevice(scen), ServoConfig(stiffness_n_per_m=100.0, damping_ns_per_m=0.0)
    )
    runner.start()
    try:
        # The simulator's proxy stays on a surface at z = 0.008 while the stylus goes to 0.005.
        def pushed_up():
            runner.set_proxy(np.array([0.0, 0.0, 0.008]))
            out = runner.latest()
            return out is not None and out.force[2] == pytest.approx(0.3, abs=1e-6)

        assert _wait(pushed_up)
        out = runner.latest()
        np.testing.assert_allclose(out.sample.position, [0.0, 0.0, 0.005], atol=1e-9)
        np.testing.assert_allclose(out.sample.user_force, [0.0, 0.0, -1.0])
    finally:
        summary = runner.stop()
    assert summary['ticks'] > 0 and summary['peak_force_n'] == pytest.approx(0.3, abs=1e-6)
    assert np.all(runner.device.last_force == 0.0)
    # The hand pressed against the spring: it gave energy, the device none (the observer).
    out = runner.latest()
    assert summary['passivity_controller'] is True and out.passivity_controller
    assert summary['injected_energy_j'] == out.total_injected_energy_j <= 0.0
    assert summary['contact_energy_j'] == out.contact_energy_j <= 0.0


def test_servo_process_with_mock_writes_force_record(tmp_path):
    record = tmp_path / 'forces.csv'
    spec = DeviceSpec(scenario=ScenarioConfig(kind='hold', point=(0.0, 0.0, 0.0)))
    runner = ServoProcess(
        spec,
        ServoConfig(stiffness_n_per_m=100.0, damping_ns_per_m=0.0, force_record_path=str(record)),
    )
    try:
        info = runner.start()
        assert info['model'] == 'mock Touch' and not info['scheduler_driven']

        def pulled():
            runner.set_proxy(np.array([0.001, 0.0, 0.0]))
            out = runner.latest()
            return out is not None and out.force[0] == pytest.approx(0.1, abs=1e-6)

        assert _wait(pulled)
        assert runner.alive and runner.poll_events() == []
        assert runner.latest().passivity_controller    # the slot crossed the process
    finally:
        summary = runner.stop()
        runner.close()
    assert summary['ticks'] > 0 and summary['fault'] == ''
    assert summary['passivity_controller'] is True and summary['passivity_limited_ticks'] == 0
    data = np.loadtxt(record, delimiter=',', skiprows=1)
    assert (
        data.shape[1] == 4
        and data[:, 1].max() == pytest.approx(0.1, abs=1e-6)
        and data[-1, 1] == 0.0
    )


def test_a_servo_process_stopped_by_a_signal_is_a_clean_stop_not_a_fault():
    """Ctrl-C reaches the servo process with its bridge (the process group): the loop ends
    through its stop path and says which signal, and the watch does not call it a fault
    (the bridge, stopping on the same signal, may see the loop gone first).
    """
    import os
    import signal

    from haptic_bridge.servo_health import ServoWatch
    runner = ServoProcess(DeviceSpec(scenario=ScenarioConfig(kind='hold', point=(0.0, 0.0, 0.0))),
                          ServoConfig())
    watch = ServoWatch()
    try:
        info = runner.start()
        assert _wait(lambda: runner.latest() is not None)
        os.kill(info['pid'], signal.SIGINT)
        assert _wait(lambda: not runner.alive)
        lines = watch.poll(runner)
    finally:
        summary = runner.stop()
        runner.close()
    assert watch.fault_text == '' and watch.stopped_text == 'servo process stopped on SIGINT'
    assert [(level, text.split(':')[0]) for level, text in lines] == [
        (HealthLevel.WARN, 'servo process stopped on SIGINT')]
    assert summary['stop_signal'] == 'SIGINT' and summary['fault'] == ''
    assert summary['ticks'] > 0


class _DeadRunner:
    """A loop that is gone, with or without the summary its stop path sends."""

    alive = False

    def __init__(self, summary):
        self.summary = summary

    def poll_events(self):
        return []

    def latest(self):
        return None


@pytest.mark.parametrize('summary', [None, {'stop_signal': ''}], ids=['no summary', 'no signal'])
def test_a_servo_loop_that_ended_without_a_signal_is_a_fault(summary):
    from haptic_bridge.servo_health import ServoWatch
    watch = ServoWatch()
    lines = watch.poll(_DeadRunner(summary))
    assert watch.fault_text == 'servo loop exited' and watch.stopped_text == ''
    assert lines == [(HealthLevel.ERROR,
                      'servo loop is not running (servo loop exited); no force, no pose')]


def test_servo_process_reports_why_the_device_did_not_open(tmp_path):
    spec = DeviceSpec(
        scenario=ScenarioConfig(kind='replay', replay_path=str(tmp_path / 'missing.csv'))
    )
    runner = ServoProcess(spec, ServoConfig())
    with pytest.raises(DeviceFault, match='does not exist'):
        runner.start()
    runner.close()


def test_servo_process_start_timeout_is_a_device_fault_and_cleans_up():
    """A servo process that does not report ready in time: DeviceFault with advice, and
    stop/close after it (the bridge's clean-up path) neither raise nor leave a process.
    """
    runner = ServoProcess(DeviceSpec(scenario=ScenarioConfig(kind='hold', point=(0.0, 0.0, 0.0))),
                          ServoConfig())
    with pytest.raises(DeviceFault, match='did not report ready within 0.0 s'):
        runner.start(timeout_s=0.0)
    assert not runner.alive
    assert runner.stop() == {}
    runner.close()
