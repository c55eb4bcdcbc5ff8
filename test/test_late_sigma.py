"""σ that comes late (issue "Real-time headroom"): the plant holds the previous σ over the
period (``actuation.late_fraction``, reproducible by seed), the state's effort says so, and
the controller makes the missed tip acceleration up over the next period (ControllerLoop):
with 5 % of the periods late the tracking error stays within 1.2× of the on-time run."""
import numpy as np

from soft_arm_control.bringup.description import STACK_TARGETS
from soft_arm_control.studies.experiment import closed_loop
from soft_arm_sim.config.experiments import load_experiment
from soft_arm_sim.plant.late_sigma import LateSigma
from soft_arm_sim.plant.sim_loop import plant_loop


def tracking_error(late: float, seconds: float = 6.0, experiment: str = 'planar_circle',
                   **extra) -> tuple[float, dict]:
    """RMS |x_d − x| over the run's second half (m), and the loop's counters."""
    p = {**load_experiment(experiment, {'adaptation.enabled': False, **extra},
                           {'actuation.late_fraction': late}), **STACK_TARGETS}
    log, law = closed_loop(p, seconds)
    half = log.t >= seconds / 2
    e = np.linalg.norm(log.xd[half] - log.x[half], axis=1)
    return float(np.sqrt(np.mean(e * e))), log


def test_late_periods_are_reproducible_by_seed():
    a = LateSigma({'actuation.late_fraction': 0.05, 'actuation.late_seed': 3})
    b = LateSigma({'actuation.late_fraction': 0.05, 'actuation.late_seed': 3})
    c = LateSigma({'actuation.late_fraction': 0.05, 'actuation.late_seed': 4})
    ks = range(4000)
    late = [a.late(k) for k in ks]
    assert late == [b.late(k) for k in reversed(ks)][::-1]    # a function of (seed, k)
    assert late != [c.late(k) for k in ks]
    assert 0.03 < np.mean(late) < 0.07


def test_a_late_period_holds_the_previous_sigma_and_the_effort_says_so():
    sim = plant_loop({**load_experiment('planar_circle'), 'actuation.late_fraction': 1.0})
    first, second = np.full(2, 0.1), np.full(2, -0.2)
    sim.command(first)                     # state 0's σ late: period 0 holds σ = 0
    sim.next_state()
    assert np.all(sim.tau_held == 0.0)
    assert np.array_equal(sim.sigma, first)  # it arrived during period 1
    sim.command(second)                    # late too: period 1 holds the first
    sim.next_state()
    np.testing.assert_array_equal(sim.tau_held, sim.synergy.nominal(None) @ first)


def test_every_late_period_is_made_up_and_the_error_stays_within_1_2_times_on_time():
    """5 % of the periods late: the loop detects each from the effort (one make-up per late
    period) and the error is not worse than 1.2× on time. The steady figure needs 30-s runs
    (docs/realtime.md: 0.090 mm against 0.096 mm on time, 0.133 mm without the make-up)."""
    on_time, _ = tracking_error(0.0)
    late, log = tracking_error(0.05)
    assert log.counts['plant_late_periods'] > 200
    assert log.counts['late_periods_made_up'] == log.counts['plant_late_periods']
    assert late <= 1.2 * on_time, (late, on_time)


def test_on_the_spatial_arm_the_make_up_is_the_held_periods_response():
    """The spatial arm (n = 40, held-period law): its internal modes relax within µs of a
    hold, so the tip's mean acceleration over a period is A Δσ with A = J P/Δ of the hold,
    far below the instantaneous J B⁻¹ S Δσ. Made up with A, 12 % of the periods late leave
    the tip within 1e-5 m of the on-time run's (3 s; with J B⁻¹ S Δσ: 1.9 mm RMS; 30-s
    steady medians in docs/realtime.md)."""
    on_time, late = (closed_loop({**load_experiment(
        'spatial_circle_fast', {'adaptation.enabled': False}, {'actuation.late_fraction': f}),
        **STACK_TARGETS}, 3.0)[0] for f in (0.0, 0.12))
    assert late.counts['late_periods_made_up'] == late.counts['plant_late_periods'] > 300
    half = on_time.t >= 1.5
    assert np.max(np.linalg.norm(late.x[half] - on_time.x[half], axis=1)) < 1e-5
