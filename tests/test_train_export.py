"""`marl-export`: the exported programs, loaded in a fresh process that does not
import marl_api, give the networks' outputs; the deployment example's model matches the problem;
`marl-eval checkpoint=` gets the run's controllers, and `marl_api.load` the run's and the export's
catalogue."""

from __future__ import annotations

import importlib.util
import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import torch

import marl_api
from marl_api.backends.exported import ExportError, load_export
from marl_api.validation import ConfigError
from marl_api.evaluation import evaluate
from marl_api.policies.networks import masked, policy_features
from marl_api.training import checkpoint
from marl_api.training.export import export_run, programs
from marl_api.training.load import checkpoint_catalogue, trained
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
    features = policy_features(problem, x, heuristic_input=run.policy_net.heuristic_input)
    valid = problem.control_mask(x)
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
            logits = masked(run.policy_net.agent_logits(features[:, l], l), valid[:, l])
            expected = run.policy_net.deferred(logits, features[:, l], l)  # deferring as the run chose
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
    assert metadata["defer_below"] == pytest.approx(metadata["metrics"][-1]["train"]["deferral"]["chosen"])


@pytest.mark.parametrize("fly_motion", ["stationary", "random"])
def test_the_deploy_scripts_model_steps_as_the_problem_under_the_moves_cost(fly_motion):
    spec = importlib.util.spec_from_file_location("deploy_autonomous", SCRIPTS / "deploy_autonomous.py")
    deploy = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(deploy)
    problem = marl_api.problems.SpidersAndFlies(
        size=(4, 4), spiders=2, flies=3, fly_motion=fly_motion, stage_cost="moves"
    )
    model = deploy.SpidersFlies(problem.config())
    generator = torch.Generator().manual_seed(3)
    x = problem.initial_states(200, generator)
    u = torch.randint(problem.num_controls, (len(x), problem.num_agents), generator=generator)
    uniform = torch.rand(len(x), problem.num_flies, generator=generator)
    next_x, cost = problem.step(x, u, problem.disturbance_from_uniform(uniform))
    mine = model.step(x, u, uniform)
    assert torch.equal(mine[0], next_x) and torch.equal(mine[1], cost.double()) and (cost >= 1).all()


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
        "heuristic",
        "heuristic_multiagent",
        "base",
        "base_multiagent",
        "policy",
        "policy_multiagent",
        "autonomous",
        "autonomous_base",
    ]
    catalogue = checkpoint_catalogue(str(root / "run"), rollout)
    controllers = catalogue.controllers(names)
    assert list(controllers) == names
    problem = catalogue.problem
    x = problem.initial_states(9, torch.Generator().manual_seed(3))
    assert torch.equal(controllers["base"](x), run.base(x))  # mu^1 of the iteration-1 checkpoint
    report = evaluate(problem, controllers, problem.initial_states(20, torch.Generator().manual_seed(0)), max_steps=50)
    assert all(r.terminated > 0.5 for r in report.values())


@pytest.mark.quick
def test_marl_api_load_gives_the_catalogue_of_a_run_folder_a_checkpoint_file_and_an_export(exported):
    root, run = exported
    saved = checkpoint.load(root / "run" / "iter_0001.pt")
    x = run.problem.initial_states(16, torch.Generator().manual_seed(5))
    folder, file, export = (
        marl_api.load(root / "run"),
        marl_api.load(root / "run" / "iter_0000.pt"),
        marl_api.load(root / "export"),
    )
    assert (folder.kind, folder.iteration, file.kind, file.iteration) == ("checkpoint", 1, "checkpoint", 0)
    assert (export.kind, export.iteration) == ("export", 1)
    for loaded in (folder, export):  # mu^1 as the base, mu^2 as the policy, J~_1
        assert loaded.problem.config() == run.problem.config()
        assert torch.equal(loaded.heuristic(x), run.problem.base_policy()(x))
        assert torch.equal(loaded.base(x), run.base(x)) and torch.equal(loaded.policy(x), run.policy(x))
        assert torch.allclose(loaded.value(x), folder.value(x))
    assert file.base is file.heuristic  # at iteration 0 mu^k is mu^0
    # the rollouts take the run's own settings (the export's: those it deploys with), but for those given
    own = saved["config"]["rollout"]
    autonomous = folder["autonomous"]
    assert (autonomous.samples, autonomous.truncation) == (own["samples"], own["truncation"])
    assert autonomous.signaling_policy is folder.policy and autonomous.terminal_cost is folder.terminal_cost
    given = marl_api.load(root / "run", rollout={"samples": 3})["base_multiagent"]
    assert (given.samples, given.truncation) == (3, own["truncation"])
    deployed = marl_api.load(root / "export", rollout={"samples": 3})["autonomous"]
    assert (deployed.samples, deployed.truncation) == (3, export.source["rollout"]["truncation"])
    generator = lambda: torch.Generator().manual_seed(2)  # noqa: E731
    assert torch.equal(export["autonomous"](x, generator()), folder["autonomous"](x, generator()))
    assert list(folder.controllers(["heuristic", "base", "policy"])) == ["heuristic", "base", "policy"]
    with pytest.raises(ConfigError, match="'trained_base' is now 'base'"):
        folder.controllers(["trained_base"])


def test_marl_api_load_refuses_what_the_commands_refuse(exported, tmp_path):
    root, _ = exported
    edited = tmp_path / "iter_0001.pt"
    state = torch.load(root / "run" / "iter_0001.pt", weights_only=True)
    state["config"]["problem"] = {"_target_": "os.system", "command": "true"}  # the checksum left as it was
    torch.save(state, edited)
    with pytest.raises(checkpoint.CheckpointError, match="its contents do not match the checksum"):
        marl_api.load(edited)
    shutil.copytree(root / "export", tmp_path / "export")
    metadata = json.loads((tmp_path / "export" / "metadata.json").read_text())
    metadata["discount"] = 0.5
    (tmp_path / "export" / "metadata.json").write_text(json.dumps(metadata))
    with pytest.raises(ExportError, match="metadata.json was changed after export"):
        marl_api.load(tmp_path / "export")
    with pytest.raises(FileNotFoundError, match="no run folder or checkpoint"):
        marl_api.load(tmp_path / "nowhere")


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
    features = policy_features(run.problem, x, heuristic_input=run.policy_net.heuristic_input)
    valid = run.problem.control_mask(x)
    previous = torch.tensor([[0, 0], [1, 0], [0, 1], [1, 1], [0, 0]])
    agent = torch.export.load(tmp_path / "export" / "signaling_agent_1.pt2").module()
    with torch.no_grad():
        logits = masked(run.policy_net.agent_logits(features[:, 1], 1, previous), valid[:, 1])
        expected = run.policy_net.deferred(logits, features[:, 1], 1)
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
