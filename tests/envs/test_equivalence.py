"""The single env and the vector env side by side: identical step by step, autoreset
included (after Gymnasium's test_cartpole_vector_equiv)."""

import gymnasium as gym
import numpy as np

SEED = 42
NUM_ENVS = 3


def test_single_and_vector_env_agree_step_by_step_through_autoreset():
    envs = gym.make_vec(
        "safeplan/Mixed-v0", num_envs=NUM_ENVS, vectorization_mode="vector_entry_point"
    )
    singles = [gym.make("safeplan/Mixed-v0").unwrapped for _ in range(NUM_ENVS)]
    vec_obs, _ = envs.reset(seed=SEED)
    single_obs = [env.reset(seed=SEED + e)[0] for e, env in enumerate(singles)]
    assert np.array_equal(vec_obs, np.stack(single_obs))

    rng = np.random.default_rng(0)
    needs_reset = [False] * NUM_ENVS
    resets_seen = 0
    for _ in range(700):  # long enough for every copy to end at least once
        actions = rng.uniform([-0.05, 0.0, 0.0], [0.05, 1.0, 0.3], size=(NUM_ENVS, 3)).astype(
            np.float32
        )
        vec_obs, vec_reward, vec_term, vec_trunc, _ = envs.step(actions)
        for e, env in enumerate(singles):
            if needs_reset[e]:  # NEXT_STEP autoreset: this step is the reset
                obs, _ = env.reset()
                reward, term, trunc = 0.0, False, False
                resets_seen += 1
            else:
                obs, reward, term, trunc, _ = env.step(actions[e])
            assert np.array_equal(vec_obs[e], obs)
            assert vec_reward[e] == reward
            assert vec_term[e] == term and vec_trunc[e] == trunc
            needs_reset[e] = term or trunc
    assert resets_seen >= NUM_ENVS


def test_same_seed_same_episode():
    def rollout():
        env = gym.make("safeplan/SuddenLaneChange-v0")
        obs, _ = env.reset(seed=7)
        env.action_space.seed(7)
        trace = [obs]
        for _ in range(100):
            obs, reward, term, trunc, _ = env.step(env.action_space.sample())
            trace.append(obs * reward)
            if term or trunc:
                break
        return np.concatenate(trace)

    assert np.array_equal(rollout(), rollout())


def test_autoreset_step_reports_the_new_episode_in_info():
    from safeplan.envs import BatchedEmergencyEnv

    env = BatchedEmergencyEnv(num_envs=2, scenario="sudden-slowdown", brake_decel=7.5)
    env.reset(seed=0)
    coast = np.zeros((2, 1, 3))
    for _ in range(400):
        _, _, _term, _trunc, info = env.step(coast)
        if info["autoreset"].any():
            e = int(np.flatnonzero(info["autoreset"])[0])
            assert not info["collision"][e].any() and info["delta_v"][e].max() == 0.0
            assert all(np.all(v[e] == 0.0) for v in info["reward_terms"].values())
            assert env.core.state.time_s[e] == 0.0
            return
    raise AssertionError("no episode ended in 400 steps")
