"""Trained policies from Python: the shipped checkpoints' graphs against the Rust policy on the
export's probe, the environment against the Rust vector environment's rollout, the ONNX file,
the evaluation and bad input."""

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import quadtrack
from quadtrack.policy import OPSET, Policy

MODELS = Path(__file__).resolve().parents[2] / "models"
#: The shipped policies, each with its export.
SHIPPED = (
    "teacher", "student", "teacher-fig9", "student-fig9", "teacher-robust", "student-robust", "teacher-robust-g099", "student-robust-g099",
)


@pytest.fixture(scope="module", params=SHIPPED)
def shipped(request):
    return request.param, Policy.load(MODELS / request.param)


def test_the_policy_acts_as_the_rust_policy_on_the_probe(shipped):
    _, policy = shipped
    # The probe is the Rust policy's own rollout (`quadtrack export`): its observations and means.
    assert policy.probe["action_mean"].shape == (32, 4)
    assert policy.probe_gap() <= 1e-5
    # One observation at a time gives the same as the batch.
    first = {k: v[:1] for k, v in policy.probe_observation().items()} if policy.stage == "student" else policy.probe["state"][0]
    assert np.abs(policy.act(first)[0] - policy.probe["action_mean"][0]).max() <= 1e-5


def test_the_environment_replays_the_rust_rollout_bit_for_bit(shipped):
    # The robust models' configs draw tasks and dynamics per episode, and the robust student's
    # camera is noisy: the environment draws as the Rust one does.
    name, policy = shipped
    probe = policy.probe
    n, steps = int(probe["envs"]), int(probe["steps"])
    env = quadtrack.TrackingVectorEnv(n, policy.observation, config=MODELS / name / "config.toml")
    obs, _ = env.reset(seed=int(probe["seed"]))
    for t in range(steps):
        rows = slice(t * n, (t + 1) * n)
        if policy.stage == "teacher":
            np.testing.assert_array_equal(obs, probe["state"][rows], err_msg=f"step {t}")
        else:
            np.testing.assert_array_equal(obs["proprio"], probe["proprio"][rows], err_msg=f"step {t}")
            np.testing.assert_array_equal(obs["depth"], probe["depth"][rows, 0], err_msg=f"step {t}")
        obs, *_ = env.step(probe["action_mean"][rows])


def test_the_onnx_file_holds_the_policy_with_its_normalisation(shipped, tmp_path):
    import onnx
    import onnxruntime as ort

    name, policy = shipped
    out = tmp_path / f"{name}.onnx"
    done = subprocess.run([sys.executable, "-m", "quadtrack.export", str(MODELS / name), str(out)], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    model = onnx.load(out)
    onnx.checker.check_model(model)
    assert [o.version for o in model.opset_import] == [OPSET]
    names = [i.name for i in model.graph.input]
    assert names == (["state"] if policy.stage == "teacher" else ["depth", "proprio"])
    assert [o.name for o in model.graph.output] == ["action_mean"]
    session = ort.InferenceSession(str(out), providers=["CPUExecutionProvider"])
    obs = policy.probe_observation()
    feeds = {"state": obs} if policy.stage == "teacher" else obs
    (mean,) = session.run(["action_mean"], feeds)
    assert np.abs(mean - policy.probe["action_mean"]).max() <= 1e-5


def test_evaluation_reports_whole_episodes_and_how_they_ended():
    teacher = Policy.load(MODELS / "teacher")
    env = quadtrack.TrackingVectorEnv(3, "state", config=MODELS / "teacher" / "config.toml")
    report = quadtrack.evaluate(teacher, env, episodes=5, seed=7)
    assert report["episodes"] == 5 and len(report["returns"]) == 5
    assert report["mean_return"] == pytest.approx(np.mean(report["returns"]))
    ends = report["truncated_fraction"] + report["collision_fraction"] + report["distance_fraction"]
    assert ends == pytest.approx(1.0)
    assert 0 < report["mean_length"] <= 500 and max(report["returns"]) <= 0.0
    # The same seed gives the same report; a sampled policy another.
    assert quadtrack.evaluate(teacher, env, episodes=5, seed=7) == report
    sampled = quadtrack.evaluate(teacher, env, episodes=5, seed=7, deterministic=False)
    assert sampled["returns"] != report["returns"]


@pytest.mark.parametrize(
    "call, error, message",
    [
        (lambda: Policy.load(MODELS / "nowhere"), FileNotFoundError, "no policy export at"),
        (lambda: Policy.load(MODELS / "README.md"), ValueError, "not a safetensors export"),
        (lambda: Policy.load(MODELS / "teacher").act(np.zeros((2, 7))), ValueError, "state: expected shape (batch, 50)"),
        (lambda: Policy.load(MODELS / "student").act(np.zeros((2, 50))), ValueError, "a student reads a dict"),
        (
            lambda: quadtrack.evaluate(Policy.load(MODELS / "student"), quadtrack.TrackingVectorEnv(1, "state")),
            ValueError,
            "the student reads 'depth'",
        ),
        (lambda: quadtrack.evaluate(Policy.load(MODELS / "teacher"), quadtrack.TrackingVectorEnv(1), episodes=0), ValueError, "episodes"),
    ],
)
def test_bad_input_raises_with_a_one_line_message(call, error, message):
    with pytest.raises(error) as raised:
        call()
    assert message in str(raised.value) and "\n" not in str(raised.value)
