"""The reward's ordering rule: a failed AV episode (a collision or off the road) never
out-earns a clean one, and a collision never costs less than leaving the road; by the
terms' bounds and on fixed policies over held-out episodes."""

import numpy as np
import pytest

from safeplan.envs.reward import RewardConfig, episode_bounds
from safeplan.experiments.evaluate import run_policy
from safeplan.seeds import EVAL_SEED
from safeplan.sim.params import SimParams
from safeplan.sim.scenarios import DEFAULT_DURATION_S

PARAMS = SimParams()
ROAD_M, DT_S = PARAMS.road.length_m, PARAMS.dt_s
# best to worst, by the rule's intent: shielded strong rule, the same unshielded, a
# full stop in lane, coasting into the emergency
ORDER = ("rss-idm-mobil-120", "idm-mobil@desired_speed_kmh=120", "full-stop", "no-op")


@pytest.mark.parametrize("competitive", [False, True])
def test_default_weights_keep_every_failed_episode_below_every_clean_one(competitive):
    bounds = episode_bounds(RewardConfig(), ROAD_M, DEFAULT_DURATION_S, DT_S, PARAMS.vehicle,
                            competitive)  # fmt: skip
    assert bounds.margin > 0
    assert bounds.collision_minus_off_road >= 0


def test_the_bound_fails_for_weights_that_pay_crashing():
    """The weights the rule replaced: 30 s of progress outweighed a crash of 10."""
    old = RewardConfig(w_collision=10.0, w_off_road=10.0, w_too_close=0.5, w_comfort=0.02,
                       w_lane=0.05)  # fmt: skip
    assert episode_bounds(old, ROAD_M, DEFAULT_DURATION_S, DT_S, PARAMS.vehicle).margin < 0
    cheap_crash = RewardConfig(w_collision=60.0, w_off_road=70.0)
    assert (
        episode_bounds(cheap_crash, ROAD_M, 45.0, DT_S, PARAMS.vehicle).collision_minus_off_road < 0
    )


@pytest.fixture(scope="module")
def held_out_returns():
    """Own returns (E, A) and failure flags of each fixed policy on 300 held-out episodes
    of ``mixed`` with 2 AVs and 2 CVs."""
    runs = {}
    for name in ORDER:
        out = run_policy(name, "mixed", 300, EVAL_SEED, n_avs=2, n_cvs=2)
        runs[name] = (out.own_return, out.failed)
    return runs


def test_fixed_policies_earn_in_the_order_of_their_driving(held_out_returns):
    means = [held_out_returns[name][0].mean() for name in ORDER]
    assert means == sorted(means, reverse=True), dict(zip(ORDER, means, strict=True))


def test_no_failed_episode_out_earns_a_clean_one_on_held_out_episodes(held_out_returns):
    returns = np.concatenate([r.ravel() for r, _ in held_out_returns.values()])
    failed = np.concatenate([f.ravel() for _, f in held_out_returns.values()])
    assert failed.any() and (~failed).any()
    assert returns[failed].max() < returns[~failed].min()
    bounds = episode_bounds(RewardConfig(), ROAD_M, DEFAULT_DURATION_S, DT_S, PARAMS.vehicle)
    assert returns[failed].max() <= bounds.best_failed
    assert returns[~failed].min() >= bounds.worst_clean
