"""3D recordings in Rerun: the scene the environment reports, `quadtrack.viz`'s logging read back
with Rerun's own reader, `python -m quadtrack.replay` end to end, and bad input."""

import collections
import sys
from pathlib import Path

import numpy as np
import pytest

import quadtrack
from quadtrack import replay, viz

rr = pytest.importorskip("rerun")
from rerun.chunk import RrdReader  # noqa: E402

MODELS = Path(__file__).resolve().parents[2] / "models"

#: Entities that carry one time point per step of an episode.
PER_STEP = (
    "/world/tracker", "/world/target", "/world/tracker/camera", "/distance/tracker_to_target", "/reward/total",
    *(f"/actions/{name}" for name in viz.ACTION_NAMES), *(f"/reward/{term}" for term in quadtrack.REWARD_TERMS),
)  # fmt: skip


def time_points(path: Path) -> dict[str, set[int]]:
    """Each entity of the file's one recording, with the `step` values it was logged at."""
    reader = RrdReader(path)
    (recording,) = reader.recordings()
    steps: dict[str, set[int]] = collections.defaultdict(set)
    for chunk in reader.stream(store=recording):
        if "step" in chunk.timeline_names:
            steps[chunk.entity_path].update(chunk.to_record_batch().column("step").to_pylist())
    return steps


def test_the_scene_is_the_simulators_world_and_moves_with_a_step():
    env = quadtrack.TrackingEnv()
    env.reset(seed=5)
    scene = env.scene()
    assert scene["episode"] == 0 and scene["step"] == 0
    assert scene["obstacle_centres"].shape == (20, 3) and scene["obstacle_radii"].shape == (20,)
    half = scene["arena_size_m"] / 2
    assert np.all(np.abs(scene["obstacle_centres"][:, :2]) <= half)
    assert np.isclose(np.linalg.norm(scene["tracker_attitude_wxyz"]), 1.0)
    low, high = env.distance_band_m
    assert low <= np.linalg.norm(scene["target_position"] - scene["tracker_position"]) <= high
    env.step(np.array([1.0, 0.0, 0.0, 0.0], np.float32))
    after = env.scene()
    assert after["step"] == 1
    assert not np.array_equal(after["tracker_position"], scene["tracker_position"])
    np.testing.assert_array_equal(after["obstacle_centres"], scene["obstacle_centres"])
    rotation = env.camera["body_from_camera"]
    np.testing.assert_allclose(rotation @ rotation.T, np.eye(3))
    # The camera's optical axis (its z) is the body's x.
    np.testing.assert_array_equal(rotation[:, 2], [1.0, 0.0, 0.0])


def test_a_scene_without_obstacles_has_none_in_three_columns(tmp_path):
    (tmp_path / "empty.toml").write_text("[obstacles]\ncount = 0\n")
    env = quadtrack.TrackingEnv(scenario=tmp_path / "empty.toml")
    env.reset(seed=1)
    assert env.scene()["obstacle_centres"].shape == (0, 3) and env.scene()["obstacle_radii"].shape == (0,)


def test_a_scene_of_an_environment_outside_the_batch_or_before_reset_is_refused():
    vector = quadtrack.TrackingVectorEnv(2)
    with pytest.raises(RuntimeError, match="reset"):
        vector.scene(0)
    vector.reset(seed=1)
    with pytest.raises(ValueError, match="index: must be an environment of the batch"):
        vector.scene(2)


def test_a_logged_episode_has_every_entity_with_a_time_point_per_step(tmp_path):
    env = quadtrack.TrackingEnv()
    recording = rr.RecordingStream("quadtrack-test", recording_id="test-episode")
    recording.save(tmp_path / "episode.rrd")
    rng = np.random.default_rng(0)
    first = viz.log_episode(env, lambda obs: rng.uniform(-1, 1, 4).astype(np.float32), seed=3, recording=recording)
    second = viz.log_episode(env, lambda obs: np.array([0.6, 0, 0, 0], np.float32), recording=recording, first_step=first.next_step)
    recording.disconnect()
    assert first.ended and first.ending in quadtrack.ENDINGS and first.steps >= 1
    steps = time_points(tmp_path / "episode.rrd")
    for entity in PER_STEP:
        assert steps[entity] == set(range(first.steps + second.steps)), entity
    for entity in ("/world/obstacles", "/world/ground", "/world/tracker/collision"):
        assert steps[entity] == {0, first.steps}, entity
    assert steps["/events"] == {0, first.steps - 1, first.steps, first.steps + second.steps - 1}


def test_the_episode_log_refuses_what_is_not_its_episode():
    env = quadtrack.TrackingEnv()
    env.reset(seed=2)
    recording = rr.RecordingStream("quadtrack-test", recording_id="test-bad")
    recording.memory_recording()
    with pytest.raises(TypeError, match="TrackingEnv"):
        viz.EpisodeLog(quadtrack.TrackingVectorEnv(1), recording=recording)
    log = viz.EpisodeLog(env, recording=recording)
    with pytest.raises(ValueError, match="action: expected 4 numbers"):
        log.step([0.0, 0.0], {}, False, False)
    with pytest.raises(ValueError, match="info: lacks the reward terms"):
        log.step([0.0] * 4, {"visibility": 0.0}, False, False)
    obs, reward, terminated, truncated, info = env.step(np.zeros(4, np.float32))
    log.step(np.zeros(4), info, True, False)
    with pytest.raises(RuntimeError, match="after the episode's end"):
        log.step(np.zeros(4), info, False, False)


def test_replay_saves_a_shipped_policys_episode_and_says_how_it_ended(tmp_path, capsys):
    out = tmp_path / "student.rrd"
    assert replay.main([str(MODELS / "student"), "--save", str(out)]) == 0
    printed = capsys.readouterr().out.splitlines()
    assert printed[-1] == f"wrote {out}"
    length = int(printed[0].split(": ")[1].split(" steps")[0])
    steps = time_points(out)
    assert steps["/world/tracker/camera"] == set(range(length))
    assert steps["/actions/thrust"] == set(range(length))


def test_replay_without_rerun_says_in_one_line_how_to_install_it(monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "rerun", None)
    assert replay.main([str(MODELS / "teacher"), "--save", "unused.rrd"]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "pip install 'quadtrack[viz]'" in err
    with pytest.raises(ImportError, match=r"pip install 'quadtrack\[viz\]'"):
        viz.EpisodeLog(quadtrack.TrackingEnv())


def test_replay_refuses_a_bad_checkpoint_with_one_line(tmp_path, capsys):
    assert replay.main([str(tmp_path), "--save", str(tmp_path / "x.rrd")]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "no policy export" in err
