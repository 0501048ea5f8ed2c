"""The Gymnasium environments: spaces, Gymnasium's own checker, seeding, autoreset, the reward
terms, a released GIL and bad input."""

import threading
import time
import warnings
from pathlib import Path

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import quadtrack

CONFIGS = Path(__file__).resolve().parents[2] / "configs"


def hover_actions(env, rng):
    """Actions around hover, as a policy starts: thrust near the hover command, small rates."""
    actions = rng.uniform(-0.2, 0.2, (env.num_envs, 4)).astype(np.float32)
    actions[:, 0] += -0.7
    return actions


def test_spaces_and_dtypes_of_every_observation():
    for observation in quadtrack.OBSERVATIONS:
        env = quadtrack.TrackingVectorEnv(3, observation=observation)
        obs, info = env.reset(seed=1)
        assert env.observation_space.contains(obs), observation
        assert env.action_space.shape == (3, 4) and env.action_space.dtype == np.float32
        obs, reward, terminated, truncated, infos = env.step(np.zeros((3, 4), np.float32))
        assert env.observation_space.contains(obs), observation
        assert reward.shape == (3,) and terminated.dtype == np.bool_ and truncated.dtype == np.bool_
    depth = quadtrack.TrackingVectorEnv(2, observation="depth").reset(seed=1)[0]["depth"]
    assert depth.shape == (2, 48, 64) and depth.dtype == np.float32 and 0.0 <= depth.min() and depth.max() <= 1.0


def test_the_layouts_name_every_float_once_and_read_the_spawned_state():
    env = quadtrack.TrackingVectorEnv(2, observation="both")
    obs, _ = env.reset(seed=1)
    for layout, vector in ((quadtrack.STATE_LAYOUT, obs["state"]), (quadtrack.PROPRIO_LAYOUT, obs["proprio"])):
        parts = sorted(layout.values())
        assert parts[0][0] == 0 and parts[-1][1] == vector.shape[1], layout
        assert all(stop == start for (_, stop), (start, _) in zip(parts, parts[1:])), layout
    state = obs["state"]
    # Each episode spawns at rest, 2 m from the target horizontally and 0.5 m above it.
    assert np.all(state[:, slice(*quadtrack.STATE_LAYOUT["velocity"])] == 0.0)
    distance = np.linalg.norm(state[:, slice(*quadtrack.STATE_LAYOUT["target_position"])], axis=1)
    np.testing.assert_allclose(distance, np.hypot(2.0, 0.5), rtol=1e-5)
    # The state's proprioception is the student's.
    start, stop = quadtrack.STATE_LAYOUT["velocity"][0], quadtrack.STATE_LAYOUT["target_velocity"][1]
    np.testing.assert_array_equal(state[:, start:stop], obs["proprio"])


def test_the_single_environment_passes_gymnasiums_checker():
    for observation in quadtrack.OBSERVATIONS:
        env = gymnasium.make("quadtrack/Tracking-v0", observation=observation)
        check_env(env.unwrapped, skip_render_check=True)


def test_the_same_seed_gives_the_same_episodes_and_another_seed_others():
    def rollout(seed):
        env = quadtrack.TrackingVectorEnv(4, observation="both")
        obs, _ = env.reset(seed=seed)
        rng = np.random.default_rng(0)
        frames = [obs["state"].copy()]
        for _ in range(60):
            obs, reward, *_ = env.step(hover_actions(env, rng))
            frames.append(np.concatenate([obs["state"].ravel(), obs["depth"].ravel()[::97], reward]))
        return frames

    a, b, c = rollout(7), rollout(7), rollout(8)
    assert all(np.array_equal(x, y) for x, y in zip(a, b))
    assert not np.array_equal(a[0], c[0])


@pytest.mark.parametrize("observation", quadtrack.OBSERVATIONS)
def test_an_episode_that_ends_resets_in_the_same_step_and_reports_how_it_ended(observation):
    env = quadtrack.TrackingVectorEnv(2, observation=observation)
    env.reset(seed=3)
    # No thrust: both quadrotors fall and hit the ground.
    fall = np.tile(np.array([-1.0, 0.0, 0.0, 0.0], np.float32), (2, 1))
    for step in range(200):
        obs, reward, terminated, truncated, infos = env.step(fall)
        if terminated.any():
            break
    else:
        pytest.fail("no episode ended in 200 steps of free fall")
    ended = terminated | truncated
    assert np.array_equal(infos["_final_obs"], ended)
    state = obs if observation == "state" else obs.get("state", obs["proprio"])
    for i in np.flatnonzero(ended):
        final = infos["final_obs"][i]
        assert env.single_observation_space.contains(final), final
        final_state = final if observation == "state" else final.get("state", final["proprio"])
        assert not np.array_equal(final_state, state[i]), "the step returns the next episode's first observation"
        assert infos["final_info"]["collision"][i] and infos["_final_info"][i]
        assert infos["reward_terms"]["collision"][i] < 0
    for i in np.flatnonzero(~ended):
        assert infos["final_obs"][i] is None
    # The next step is the new episode's: the quadrotor is back in the air, flying.
    kept = {name: values.copy() for name, values in infos["final_info"].items()}
    obs, reward, terminated, truncated, next_infos = env.step(np.zeros((2, 4), np.float32))
    assert not terminated[ended].any()
    # A step's infos are its own: the next step leaves them as they were.
    assert all(np.array_equal(infos["final_info"][name], kept[name]) for name in kept)


def test_steps_from_another_thread_give_the_same_episodes():
    def rollout(into):
        env = quadtrack.TrackingVectorEnv(16, observation="both")
        env.reset(seed=11)
        rng = np.random.default_rng(2)
        for _ in range(40):
            obs, reward, *_ = env.step(hover_actions(env, rng))
            into.append(np.concatenate([obs["state"].ravel(), obs["depth"].ravel()[::31], reward]))

    here, there = [], []
    rollout(here)
    thread = threading.Thread(target=rollout, args=(there,))
    thread.start()
    thread.join()
    assert len(there) == len(here) and all(np.array_equal(a, b) for a, b in zip(here, there))


def test_the_reward_terms_sum_to_the_reward():
    env = quadtrack.TrackingVectorEnv(8)
    env.reset(seed=5)
    rng = np.random.default_rng(1)
    for _ in range(100):
        _, reward, _, _, infos = env.step(hover_actions(env, rng))
        total = sum(infos["reward_terms"][name] for name in quadtrack.REWARD_TERMS)
        np.testing.assert_allclose(total, reward, rtol=1e-5, atol=1e-6)


def test_copy_false_returns_the_environments_own_buffers():
    env = quadtrack.TrackingVectorEnv(2, copy=False)
    first, _ = env.reset(seed=1)
    second, *_ = env.step(np.zeros((2, 4), np.float32))
    assert second is first, "one buffer, written in place"
    copied = quadtrack.TrackingVectorEnv(2)
    a, _ = copied.reset(seed=1)
    b, *_ = copied.step(np.zeros((2, 4), np.float32))
    assert b is not a


def test_the_gil_is_released_while_the_environments_step():
    env = quadtrack.TrackingVectorEnv(256, observation="depth")
    env.reset(seed=1)
    actions = np.zeros((256, 4), np.float32)
    ticks = []
    stop = threading.Event()

    def count():
        while not stop.is_set():
            ticks.append(time.perf_counter())
            time.sleep(0.0005)

    thread = threading.Thread(target=count)
    thread.start()
    time.sleep(0.01)
    start = time.perf_counter()
    for _ in range(5):
        env.step(actions)
    end = time.perf_counter()
    stop.set()
    thread.join()
    during = [t for t in ticks if start < t < end]
    # With the GIL held the thread could not run at all during a step.
    assert len(during) >= 5, f"{len(during)} ticks of another thread during {end - start:.3f} s of steps"


def test_a_scenario_and_a_config_change_the_task():
    plain = quadtrack.TrackingVectorEnv(4, observation="depth")
    dense = quadtrack.TrackingVectorEnv(4, observation="depth", scenario=CONFIGS / "scenarios/dense-obstacles.toml")
    robust = quadtrack.TrackingVectorEnv(4, observation="depth", config=CONFIGS / "robust.toml")
    images = [env.reset(seed=2)[0]["depth"] for env in (plain, dense, robust)]
    assert not np.array_equal(images[0], images[1])
    assert not np.array_equal(images[0], images[2])
    # The robust config's sensor gives depths in centimetres (thousandths of the 10 m range) and
    # reads a missing pixel as the far end, not as 0.
    steps = [image * 1000.0 for image in images]
    assert np.allclose(steps[2], np.round(steps[2]), atol=1e-3), "the robust config's depths come in steps"
    assert not np.allclose(steps[0], np.round(steps[0]), atol=1e-3), "exact depths do not"
    assert not (images[2] == 0.0).any(), "the robust config's missing pixels read as far"


@pytest.mark.parametrize(
    "make, error, needle",
    [
        (lambda: quadtrack.TrackingVectorEnv(0), ValueError, "num_envs"),
        (lambda: quadtrack.TrackingVectorEnv(1, observation="rgb"), ValueError, "observation"),
        (lambda: quadtrack.TrackingVectorEnv(1, config="/nonexistent.toml"), ValueError, "cannot read config"),
        # Refused before allocating: a billion environments need far more than any test machine has.
        (lambda: quadtrack.TrackingVectorEnv(10**9, "state"), ValueError, "`num_envs` = 1000000000 needs"),
        (lambda: quadtrack.TrackingVectorEnv(10**7, "depth"), ValueError, "available"),
    ],
)
def test_bad_construction_raises_with_one_line(make, error, needle):
    with pytest.raises(error) as raised:
        make()
    assert needle in str(raised.value) and "\n" not in str(raised.value)


def test_bad_configs_and_scenarios_name_the_field(tmp_path):
    cases = [
        ("config", "[sim.obstacles]\ncont = 3\n", "cont"),
        ("config", "[sim.reward]\ndistance_max_m = 0.5\n", "reward.distance_max_m"),
        ("config", "[ppo_typo]\nx = 1\n[sim]\n", "ppo_typo"),
        ("scenario", "[reward]\ncollision_penalty = 1.0\n", "cannot be set by a scenario"),
        ("scenario", "[camera]\nwidth_px = 8\n", "camera.width_px"),
    ]
    for kind, text, needle in cases:
        path = tmp_path / "bad.toml"
        path.write_text(text)
        with pytest.raises(ValueError) as raised:
            quadtrack.TrackingVectorEnv(1, **{kind: path})
        message = str(raised.value)
        assert needle in message and "\n" not in message, (text, message)


def test_bad_actions_and_a_step_before_reset_raise_with_one_line():
    env = quadtrack.TrackingVectorEnv(2)
    with pytest.raises(RuntimeError, match="step before reset"):
        env.step(np.zeros((2, 4), np.float32))
    env.reset(seed=1)
    nan = np.zeros((2, 4), np.float32)
    nan[1, 2] = np.nan
    for actions, error, needle in [
        (np.zeros((2, 3), np.float32), ValueError, "expected shape (2, 4)"),
        (np.zeros(8, np.float32), ValueError, "expected shape"),
        (np.array([["a"] * 4] * 2), TypeError, "must be numbers"),
        (nan, ValueError, "not finite at environment 1, component 2"),
    ]:
        with pytest.raises(error) as raised:
            env.step(actions)
        assert needle in str(raised.value) and "\n" not in str(raised.value)
    # Nothing was stepped by the refused calls, and float64 actions are taken.
    env.step(np.zeros((2, 4), np.float64))


def test_render_modes_give_frames_of_their_shape_and_the_checker_passes():
    for mode, shape, dtype in [("rgb_array", (60, 80, 3), np.uint8), ("depth_array", (48, 64), np.float32)]:
        env = quadtrack.TrackingVectorEnv(2, render_mode=mode, render_size=(60, 80))
        env.reset(seed=3)
        frames = env.render()
        assert isinstance(frames, tuple) and len(frames) == 2, "a frame per environment, as Gymnasium's vector envs"
        assert all(f.shape == shape and f.dtype == dtype for f in frames), (mode, frames[0].shape, frames[0].dtype)
        single = gymnasium.make("quadtrack/Tracking-v0", render_mode=mode)
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            check_env(single.unwrapped)
        # The checker's other warnings are about the observation's infinite bounds.
        rendering = [str(w.message) for w in caught if "render" in str(w.message).lower()]
        assert not rendering, (mode, rendering)
    assert quadtrack.TrackingVectorEnv(1).render() is None, "no render mode, no frame"


def test_a_frame_changes_as_the_quadrotor_moves_and_shows_the_target_ahead_of_it():
    env = quadtrack.TrackingVectorEnv(1, render_mode="rgb_array", render_size=(120, 160))
    env.reset(seed=1)
    first = env.render()[0]
    # The target starts 2 m from the tracker, which faces it: its blue disc is in the frame.
    target_blue = (first[..., 2] > 180) & (first[..., 0] < 80) & (first[..., 1] < 120)
    assert target_blue.sum() > 10, "the target is drawn"
    tracker_red = (first[..., 0] > 180) & (first[..., 1] < 80) & (first[..., 2] < 80)
    assert tracker_red.sum() > 5, "the tracker is drawn"
    rng = np.random.default_rng(0)
    for _ in range(25):
        env.step(hover_actions(env, rng))
    assert (env.render()[0] != first).any(), "the view follows the flight"


@pytest.mark.parametrize("size", [(8, 80), (80, 5000), (60.0, 80), (60,)])
def test_a_bad_render_size_is_refused_with_one_line(size):
    with pytest.raises(ValueError) as raised:
        quadtrack.TrackingVectorEnv(1, render_mode="rgb_array", render_size=size)
    assert "render_size" in str(raised.value) and "\n" not in str(raised.value)


def test_a_bad_render_mode_is_refused_with_one_line():
    with pytest.raises(ValueError, match="render_mode: must be None or one of rgb_array, depth_array"):
        quadtrack.TrackingVectorEnv(1, render_mode="human")


def test_one_array_passed_for_two_arguments_is_refused_not_a_panic():
    core = quadtrack.VecCore(2)
    core.reset(1)
    shared = np.zeros((2, core.state_len), np.float32)
    empty = np.zeros((0,), np.float32)
    with pytest.raises(ValueError, match="the same array is passed for another argument") as raised:
        core.observe(shared, empty, empty)
    assert "\n" not in str(raised.value)
    with pytest.raises(ValueError, match="the same array"):
        core.step(np.zeros((2, 4), np.float32), shared, shared, empty)


def test_record_video_writes_a_frame_for_the_reset_and_each_step(tmp_path):
    moviepy = pytest.importorskip("moviepy")
    from gymnasium.wrappers import RecordVideo

    scenario = tmp_path / "short.toml"
    scenario.write_text("[episode]\nmax_steps = 30\n")
    single = gymnasium.make("quadtrack/Tracking-v0", scenario=scenario, render_mode="rgb_array", render_size=(64, 96))
    env = RecordVideo(single, str(tmp_path / "videos"), episode_trigger=lambda _: True, disable_logger=True)
    env.reset(seed=1)
    steps, done = 0, False
    while not done:
        _, _, terminated, truncated, _ = env.step(np.array([-0.7, 0.0, 0.0, 0.0], np.float32))
        steps, done = steps + 1, terminated or truncated
    env.close()
    (video,) = (tmp_path / "videos").glob("*.mp4")
    clip = moviepy.VideoFileClip(str(video))
    frames = sum(1 for _ in clip.iter_frames())
    clip.close()
    assert frames == steps + 1, (frames, steps)


def test_the_vector_record_video_tiles_every_environment_into_one_video(tmp_path):
    moviepy = pytest.importorskip("moviepy")
    from gymnasium.wrappers.vector import RecordVideo

    env = quadtrack.TrackingVectorEnv(4, render_mode="rgb_array", render_size=(48, 64))
    env = RecordVideo(env, str(tmp_path / "videos"), step_trigger=lambda step: step == 0, video_length=20)
    env.reset(seed=2)
    rng = np.random.default_rng(0)
    for _ in range(30):
        env.step(hover_actions(env, rng))
    env.close()
    (video,) = (tmp_path / "videos").glob("*.mp4")
    clip = moviepy.VideoFileClip(str(video))
    frames = [frame for frame in clip.iter_frames()]
    clip.close()
    assert len(frames) == 21, "the reset's frame and one for each of the 20 steps recorded"
    assert frames[0].shape == (96, 128, 3), "the four environments tiled two by two"
