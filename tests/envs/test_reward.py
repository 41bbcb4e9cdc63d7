"""Each reward term fires in a situation built for it, and stays silent otherwise;
cooperative and competitive modes combine the AVs' rewards as documented."""

import numpy as np
import pytest

from safeplan.envs.reward import RewardConfig
from tests.envs.helpers import act, core_with

W = RewardConfig()  # the default weights


def terms_of(info, agent: int = 0) -> dict[str, float]:
    return {k: float(v[0, agent]) for k, v in info["reward_terms"].items()}


def test_free_driving_earns_progress_and_nothing_else():
    core = core_with([400.0, 100.0], [25.0, 25.0])  # 300 m behind a steady CV
    _, reward, term, trunc, info = act(core)
    terms = terms_of(info)
    assert terms["progress"] == pytest.approx(0.1 * 25.0 / (120 / 3.6))
    for name in ("collision", "too_close", "off_road", "arrival", "lane"):
        assert terms[name] == 0.0, name
    assert reward[0, 0] == pytest.approx(sum(terms.values()))
    assert not term[0, 0] and not trunc[0, 0]


def test_speeding_is_charged():
    core = core_with([800.0, 100.0], [20.0, 40.0])
    _, _, _, _, info = act(core)
    v_max = 120 / 3.6
    assert terms_of(info)["progress"] == pytest.approx(0.1 * (v_max - (40.0 - v_max)) / v_max)


def test_crash_fires_collision_scaled_by_delta_v_and_terminates():
    core = core_with([105.0, 100.0], [0.0, 20.0])  # 0.2 m gap, closing at 20 m/s
    _, _, term, _, info = act(core)
    terms = terms_of(info)
    assert term[0, 0] and info["collision"][0, 0]
    delta_v = info["delta_v"][0, 0]
    assert delta_v == pytest.approx(10.0)  # equal masses: half of 20 m/s
    assert terms["collision"] == pytest.approx(-W.w_collision * (1.0 + delta_v / W.delta_v_ref_mps))
    assert info["collisions"][0, 0] == 1 and info["chain_collisions"][0, 0] == 0


def test_too_close_fires_below_the_ttc_threshold_only():
    close = core_with([130.0, 100.0], [20.0, 30.0])  # gap 25.2 m, closing 10: TTC 2.5 s
    far = core_with([200.0, 100.0], [20.0, 30.0])
    tight = core_with([122.0, 100.0], [20.0, 30.0])  # TTC about 1.7 s
    assert terms_of(act(close)[4])["too_close"] == 0.0
    assert terms_of(act(far)[4])["too_close"] == 0.0
    assert terms_of(act(tight)[4])["too_close"] < 0.0


def test_jerk_fires_comfort():
    core = core_with([400.0, 100.0], [25.0, 25.0])
    smooth = terms_of(act(core, (0.0, 0.0, 0.0))[4])["comfort"]
    _, _, _, _, info = act(core, (0.0, 0.0, 1.0))  # slam the brake
    assert smooth == 0.0
    assert terms_of(info)["comfort"] < -W.w_comfort * 5.0  # |jerk| of about 78 m/s^3
    assert info["jerk"][0, 0] == pytest.approx(7.848 / 0.1, rel=1e-3)


def test_leaving_the_road_fires_off_road_and_terminates():
    core = core_with([400.0, 100.0], [25.0, 25.0], lanes=[0, 0])
    fired = False
    for _ in range(40):
        _, _, term, _, info = act(core, (-1.0, 0.0, 0.0))
        if term[0, 0]:
            fired = terms_of(info)["off_road"] == -W.w_off_road and info["off_road"][0, 0]
            break
    assert fired


def test_arrival_pays_the_bonus_and_terminates():
    core = core_with(
        [200.0, 882.0], [25.0, 25.0], lanes=[0, 1]
    )  # front bumper 1.6 m before the end
    _, _, term, _, info = act(core)
    assert term[0, 0] and info["arrived"][0, 0]
    assert terms_of(info)["arrival"] == W.w_arrival
    assert info["time_of_arrival"][0, 0] == pytest.approx(0.1)


def test_truncation_at_the_time_limit():
    core = core_with([400.0, 100.0], [25.0, 25.0], time_limit_s=0.3)
    flags = [act(core)[3][0, 0] for _ in range(3)]
    assert flags == [False, False, True]


def test_cooperative_reward_includes_other_avs_in_range_only():
    # two AVs in different lanes; one 50 m from the other, then 200 m
    near = core_with([600.0, 150.0, 100.0], [20.0, 25.0, 30.0], lanes=[3, 1, 0], n_avs=2)
    _, reward, _, _, info = act(near)
    own = [sum(v[0, i] for k, v in info["reward_terms"].items() if k != "shared") for i in (0, 1)]
    assert reward[0, 0] == pytest.approx(own[0] + own[1])
    assert reward[0, 1] == pytest.approx(own[1] + own[0])
    far = core_with([600.0, 300.0, 100.0], [20.0, 25.0, 30.0], lanes=[3, 1, 0], n_avs=2)
    _, reward, _, _, info = act(far)
    assert info["reward_terms"]["shared"][0].tolist() == [0.0, 0.0]
    own0 = sum(v[0, 0] for k, v in info["reward_terms"].items() if k != "shared")
    assert reward[0, 0] == pytest.approx(own0)


def test_competitive_arrival_term_is_zero_sum():
    core = core_with(
        [100.0, 882.0, 500.0], [20.0, 25.0, 25.0], lanes=[3, 1, 0], n_avs=2, mode="competitive"
    )
    _, reward, _, _, info = act(core)
    shared = info["reward_terms"]["shared"][0]
    assert shared[0] == pytest.approx(5.0) and shared[1] == pytest.approx(-5.0)
    assert shared.sum() == pytest.approx(0.0)
    own = sum(v[0, 0] for k, v in info["reward_terms"].items() if k != "shared")
    assert reward[0, 0] == pytest.approx(own + 5.0)


def test_finished_avs_get_nothing_more():
    core = core_with([105.0, 100.0], [0.0, 20.0])
    assert act(core)[2][0, 0]  # crashes
    _, reward, term, trunc, info = act(core)
    assert reward[0, 0] == 0.0 and not term[0, 0] and not trunc[0, 0]
    assert all(v[0, 0] == 0.0 for v in info["reward_terms"].values())
    assert np.all(core.episode_over)
