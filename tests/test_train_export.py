"""`marl-export`: the exported programs, loaded in a fresh process that does not
import marl_api, give the networks' outputs; the deployment example's model matches the problem;
`marl-eval checkpoint=` gets the run's controllers."""

from __future__ import annotations

import importlib.util
import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from marl_api.backends.exported import ExportError, load_export
from marl_api.evaluation import evaluate
from marl_api.policies.networks import masked, policy_features
from marl_api.training import checkpoint
from marl_api.training.export import export_run, programs
from marl_api.training.load import checkpoint_controllers, trained
from train_helpers import TINY, compose_train, train_in_process

SCRIPTS = Path(__file__).resolve().parents[1] / "scripts"
FRESH = """
import sys, torch
folder, inputs, outputs = sys.argv[1:]
sys.path.insert(0, {scripts!r})
import deploy_autonomous as deploy
data = torch.load(inputs, weights_only=True)
metadata, programs, model, example = deploy.load(__import__("pathlib").Path(folder))
out = {{name: programs[name](*args) for name, args in data["calls"].items()}}
x, u, uniform = data["states"], data["controls"], data["uniform"]
out["model_step"] = model.step(x, u, uniform)
out["model_features"] = deploy.policy_features(metadata, model, x)
out["model_terminal"] = model.terminal(x)
assert not any(m.startswith("marl_api") for m in sys.modules), "the fresh process imported marl_api"
torch.save(out, outputs)
"""


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    root = tmp_path_factory.mktemp("export")
    # keep_better=false: mu^1 is the base of iteration 1 (a network), whatever it costs
    train_in_process(root / "run", [*TINY, "trainer.gif=false", "trainer.keep_better=false"])
    saved = checkpoint.load(root / "run" / "iter_0001.pt")
    run = trained(saved)
    export_run(run.problem, run.policy_net, run.base, run.value_net, saved, root / "export")
    return root, run


def test_exported_programs_match_the_networks_in_a_fresh_process(exported, tmp_path):
    root, run = exported
    problem = run.problem
    generator = torch.Generator().manual_seed(7)
    x = problem.initial_states(37, generator)  # another batch size than the export's example
    features, valid = policy_features(problem, x), problem.control_mask(x)
    calls = {f"signaling_agent_{l}": (features[:, l], valid[:, l]) for l in range(problem.num_agents)}
    calls.update(policy=(features, valid), base_policy=(features, valid), value=(problem.features(x),))
    u = torch.randint(problem.num_controls, (len(x), problem.num_agents), generator=generator)
    uniform = torch.rand(len(x), problem.num_flies, generator=generator)
    torch.save({"calls": calls, "states": x, "controls": u, "uniform": uniform}, tmp_path / "in.pt")
    done = subprocess.run(
        [
            sys.executable,
            "-c",
            FRESH.format(scripts=str(SCRIPTS)),
            str(root / "export"),
            str(tmp_path / "in.pt"),
            str(tmp_path / "out.pt"),
        ],
        capture_output=True,
        text=True,
    )
    assert done.returncode == 0, done.stderr
    out = torch.load(tmp_path / "out.pt", weights_only=True)
    with torch.no_grad():
        for l in range(problem.num_agents):
            expected = masked(run.policy_net.agent_logits(features[:, l], l), valid[:, l])
            assert torch.equal(out[f"signaling_agent_{l}"], expected)
        assert torch.equal(out["policy"], run.policy(x))
        assert torch.equal(out["base_policy"], run.base(x))
        assert torch.equal(out["value"], run.value_net(problem.features(x)))
    next_x, cost = problem.step(x, u, problem.disturbance_from_uniform(uniform))
    assert torch.equal(out["model_step"][0], next_x) and torch.equal(out["model_step"][1], cost.double())
    assert torch.equal(out["model_features"], features)
    assert torch.equal(out["model_terminal"], problem.is_terminal(x))
    metadata = json.loads((root / "export" / "metadata.json").read_text())
    assert metadata["iteration"] == 1 and metadata["problem"]["size"] == [4, 4]
    assert metadata["controls"]["encoding"] == ["stay", "+row", "-row", "+col", "-col"]
    assert len(metadata["metrics"]) == 2 and metadata["features"]["policy"] == features.shape[-1]


def test_deploy_script_runs_autonomous_rollout(exported):
    root, _ = exported
    done = subprocess.run(
        [sys.executable, str(SCRIPTS / "deploy_autonomous.py"), str(root / "export"), "--episodes", "8"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == 0, done.stderr
    assert "autonomous rollout controls" in done.stdout and "autonomous  mean cost" in done.stdout


def test_marl_eval_gets_the_runs_controllers(exported):
    root, run = exported
    rollout = compose_train(["rollout.samples=2", "rollout.truncation=4"]).rollout
    names = [
        "base",
        "multiagent",
        "trained_base",
        "trained_base_multiagent",
        "policy",
        "policy_multiagent",
        "autonomous",
        "autonomous_base",
    ]
    problem, controllers, _ = checkpoint_controllers(str(root / "run"), names, rollout)
    assert list(controllers) == names
    x = problem.initial_states(9, torch.Generator().manual_seed(3))
    assert torch.equal(controllers["trained_base"](x), run.base(x))  # mu^1 of the iteration-1 checkpoint
    report = evaluate(problem, controllers, problem.initial_states(20, torch.Generator().manual_seed(0)), max_steps=50)
    assert all(r.terminated > 0.5 for r in report.values())


ONNX_PROGRAMS = ["base_policy", "policy", "signaling_agent_0", "signaling_agent_1", "value"]


@pytest.fixture(scope="module")
def onnx_export(exported, tmp_path_factory):
    """The run exported with `format=onnx`: its folder and its run."""
    pytest.importorskip("onnx")
    pytest.importorskip("onnxscript")
    root, run = exported
    out = tmp_path_factory.mktemp("onnx")
    export_run(
        run.problem,
        run.policy_net,
        run.base,
        run.value_net,
        checkpoint.load(root / "run" / "iter_0001.pt"),
        out,
        onnx=True,
    )
    return out, run


def test_onnx_export_writes_checked_models(onnx_export):
    import onnx

    out, _ = onnx_export
    assert sorted(path.stem for path in out.glob("*.onnx")) == ONNX_PROGRAMS
    for name in ONNX_PROGRAMS:
        onnx.checker.check_model(str(out / f"{name}.onnx"))


def test_onnx_runtime_runs_the_exported_files_as_the_torch_programs(onnx_export):
    """ONNX Runtime gives the `.pt2` programs' outputs at a batch size other than the export's
    (the batch dimension is dynamic): equal controls, logits and values to float32 rounding, -inf
    exactly where a control is invalid."""
    ort = pytest.importorskip("onnxruntime")
    out, run = onnx_export
    x = run.problem.initial_states(37, torch.Generator().manual_seed(9))
    calls = programs(run.problem, run.policy_net, run.base, run.value_net, x)
    assert sorted(calls) == ONNX_PROGRAMS
    for name, (_, inputs) in calls.items():
        session = ort.InferenceSession(str(out / f"{name}.onnx"), providers=["CPUExecutionProvider"])
        (got,) = session.run(None, {arg.name: value.numpy() for arg, value in zip(session.get_inputs(), inputs)})
        got, expected = torch.from_numpy(got), torch.export.load(out / f"{name}.pt2").module()(*inputs)
        assert got.shape == expected.shape and got.dtype == expected.dtype, name
        if expected.is_floating_point():
            assert torch.equal(torch.isinf(got), torch.isinf(expected)), name
            finite = torch.isfinite(expected)
            torch.testing.assert_close(got[finite], expected[finite], rtol=1e-5, atol=1e-5)
        else:
            assert torch.equal(got, expected), name


def test_shared_reformulated_networks_export_with_their_prefix_input(tmp_path):
    from test_train_reformulated import EXAMPLE_5

    train_in_process(
        tmp_path / "run", ["policy=reformulated", "policy.sharing=shared", *EXAMPLE_5, "trainer.keep_better=false"]
    )
    saved = checkpoint.load(tmp_path / "run" / "iter_0001.pt")
    run = trained(saved)
    export_run(run.problem, run.policy_net, run.base, run.value_net, saved, tmp_path / "export")
    x = run.problem.initial_states(5)
    features, valid = policy_features(run.problem, x), run.problem.control_mask(x)
    previous = torch.tensor([[0, 0], [1, 0], [0, 1], [1, 1], [0, 0]])
    agent = torch.export.load(tmp_path / "export" / "signaling_agent_1.pt2").module()
    with torch.no_grad():
        expected = masked(run.policy_net.agent_logits(features[:, 1], 1, previous), valid[:, 1])
    assert torch.equal(agent(features[:, 1], valid[:, 1], previous), expected)
    policy = torch.export.load(tmp_path / "export" / "policy.pt2").module()
    assert torch.equal(policy(features, valid), run.policy(x))
    assert run.policy(x).tolist() == [[1, 1]] * 5


def edit_discount(folder):
    metadata = json.loads((folder / "metadata.json").read_text())
    metadata["discount"] = 0.5
    (folder / "metadata.json").write_text(json.dumps(metadata, indent=2) + "\n")


def edit_controls(folder):
    metadata = json.loads((folder / "metadata.json").read_text())
    metadata["num_controls"] += 1
    (folder / "metadata.json").write_text(json.dumps(metadata, indent=2) + "\n")


def flip_program(folder):
    data = bytearray((folder / "policy.pt2").read_bytes())
    data[len(data) // 2] ^= 0xFF
    (folder / "policy.pt2").write_bytes(bytes(data))


def drop_program(folder):
    (folder / "value.pt2").unlink()


@pytest.mark.quick
@pytest.mark.parametrize(
    "edit, message",
    [
        (edit_discount, "metadata.json was changed after export"),
        (edit_controls, "metadata.json was changed after export"),
        (flip_program, "policy.pt2 was changed after export"),
        (drop_program, "value.pt2"),
    ],
)
def test_an_edited_export_is_refused_naming_what_changed(exported, edit, message, tmp_path):
    spec = importlib.util.spec_from_file_location("deploy_autonomous", SCRIPTS / "deploy_autonomous.py")
    deploy = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(deploy)
    root, _ = exported
    folder = tmp_path / "export"
    shutil.copytree(root / "export", folder)
    load_export(folder)  # intact: loads
    edit(folder)
    with pytest.raises(ExportError, match=message):
        load_export(folder)
    if edit is not drop_program:  # the plain-torch deploy script checks the same checksums
        with pytest.raises(SystemExit, match=message):
            deploy.verified(folder)
