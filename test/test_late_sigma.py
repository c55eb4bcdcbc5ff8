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


def tracking_error(late: float, seconds: float = 6.0, **extra) -> tuple[float, dict]:
    """RMS |x_d − x| over the run's second half (m), and the loop's counters."""
    p = {**load_experiment('planar_circle', {'adaptation.enabled': False, **extra},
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
