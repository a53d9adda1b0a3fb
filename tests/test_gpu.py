"""On a GPU (`scripts/gpu_check.sh`; skipped where torch sees none): the same numbers as on the CPU.

The disturbances come from integer hashes and everything a generator draws is drawn on the CPU, so
the simulator gives the CPU's trajectories, exact DP and rollout on a heuristic base the CPU's
decisions, and networks the CPU's outputs up to float rounding; a run trained on the GPU resumes,
evaluates and deploys on the CPU. `MARL_TEST_DEVICE` names the device (default `cuda`).
"""

import os

import pytest
import torch

import marl_api
from marl_api import devices
from marl_api.evaluation import run_episodes
from marl_api.exact import optimal_policy
from marl_api.policies.networks import NetworkPolicy
from marl_api.problems import SpidersAndFlies
from marl_api.rollout import AutonomousRollout, MultiagentRollout, q_factors
from marl_api.training.checkpoint import load as load_checkpoint
from test_devices import networks, problems

DEVICE = torch.device(os.environ.get("MARL_TEST_DEVICE", "cuda"))
pytestmark = [
    pytest.mark.gpu,
    pytest.mark.skipif(DEVICE.type == "cuda" and not torch.cuda.is_available(), reason="torch sees no GPU"),
]
SIZES = [
    "trainer=smoke",
    "trainer.iterations=1",
    "trainer.states=400",
    "trainer.trajectories=60",
    "trainer.policy_episodes=100",
    "trainer.label_episodes=30",
    "trainer.revisit=0.25",
    "eval.episodes=30",
    "trainer.gif=false",
    "progress=false",
]


def generator(seed: int) -> torch.Generator:
    return torch.Generator().manual_seed(seed)


@pytest.mark.parametrize("name", list(problems()))
def test_the_simulator_gives_the_cpu_trajectories(name):
    cpu = problems()[name]
    gpu = cpu.to(DEVICE)
    x = cpu.sample_initial(512, generator(0))
    on_gpu = gpu.sample_initial(512, generator(0))
    assert on_gpu.device.type == DEVICE.type and torch.equal(on_gpu.cpu(), x)
    w = cpu.sample_disturbance((len(x),), generator(1))
    moved, cost = cpu.step(x, cpu.base_policy()(x), w)
    moved_gpu, cost_gpu = gpu.step(on_gpu, gpu.base_policy()(on_gpu), gpu.sample_disturbance((len(x),), generator(1)))
    assert torch.equal(moved_gpu.cpu(), moved) and torch.equal(cost_gpu.cpu(), cost)
    plain = run_episodes(cpu, cpu.base_policy(), x, 60, seed=3)
    there = run_episodes(gpu, gpu.base_policy(), on_gpu, 60, seed=3)
    assert torch.allclose(there.costs, plain.costs, rtol=0, atol=1e-9) and there.terminated == plain.terminated


@pytest.mark.parametrize("name", list(problems()))
def test_rollout_on_a_heuristic_base_gives_the_cpu_decisions(name):
    cpu = problems()[name]
    gpu = cpu.to(DEVICE)
    x = cpu.sample_initial(64, generator(0))
    settings = {"samples": 4, "truncation": 5, "significance": 1.0}
    for kind in (MultiagentRollout, AutonomousRollout):
        plain = kind(cpu, cpu.base_policy(), **settings)(x, generator(2))
        there = kind(gpu, gpu.base_policy(), **settings)(x.to(DEVICE), generator(2))
        assert there.device.type == DEVICE.type and torch.equal(there.cpu(), plain), kind.__name__
    candidates = torch.stack([cpu.base_policy()(x), plain], dim=1)
    q = q_factors(cpu, x, candidates, cpu.base_policy(), samples=4, truncation=5, seed=9)
    q_gpu = q_factors(gpu, x.to(DEVICE), candidates.to(DEVICE), gpu.base_policy(), samples=4, truncation=5, seed=9)
    assert torch.allclose(q_gpu.mean.cpu(), q.mean, rtol=1e-12, atol=1e-12)


def test_exact_dp_gives_the_cpu_decisions():
    cpu = SpidersAndFlies(size=5, spiders=2, flies=2, fly_motion="random")
    x = cpu.sample_initial(4, generator(0))
    policy = optimal_policy(cpu.to(DEVICE), x.to(DEVICE))
    assert torch.equal(policy(x.to(DEVICE)).cpu(), optimal_policy(cpu, x)(x))


@pytest.mark.parametrize("view", ["agent", "entities"])
def test_networks_agree_with_the_cpu_up_to_rounding(view):
    cpu = problems()["grid"]
    gpu = cpu.to(DEVICE)
    policy_net, value_net = networks(cpu, view, heuristic_input=True)
    x = cpu.sample_initial(4096, generator(0))
    plain = NetworkPolicy(cpu, policy_net)(x)
    there = NetworkPolicy(gpu, policy_net.to(DEVICE))(x.to(DEVICE)).cpu()
    assert (there == plain).double().mean() >= 0.999
    value = value_net(cpu.features(x))
    assert torch.allclose(value_net.to(DEVICE)(gpu.features(x.to(DEVICE))).cpu(), value, atol=1e-4)


def test_a_run_trained_on_the_gpu_resumes_evaluates_and_deploys_on_the_cpu(tmp_path):
    problem = SpidersAndFlies(size=6, spiders=2, flies=2)
    on_gpu = marl_api.train(problem, tmp_path / "run", SIZES, say=lambda *_: None, device=str(DEVICE))
    on_cpu = marl_api.train(problem, tmp_path / "cpu", SIZES, say=lambda *_: None, device="cpu")
    base = on_gpu[0]["eval"]["base"]["mean_cost"]
    assert base == on_cpu[0]["eval"]["base"]["mean_cost"]  # the heuristic's episodes: the same numbers
    saved = load_checkpoint(tmp_path / "run" / "iter_0000.pt")
    assert all(t.device.type == "cpu" for t in saved["networks"]["policy"].values())
    resumed = marl_api.train(
        problem, tmp_path / "run", [*SIZES, "trainer.iterations=2"], say=lambda *_: None, device="cpu"
    )
    assert [entry["iteration"] for entry in resumed] == [0, 1]
    catalogue = marl_api.load(tmp_path / "run", device="cpu")
    x = catalogue.problem.sample_initial(16, generator(0))
    assert x.device.type == "cpu" and catalogue.policy(x).shape == (16, 2)
    marl_api.export(tmp_path / "run", tmp_path / "export")
    exported = marl_api.load(tmp_path / "export")
    assert exported.policy(x).shape == (16, 2)


@pytest.mark.skipif(DEVICE.type != "cuda", reason="the memory bound holds on a GPU")
def test_a_batch_that_cannot_fit_is_refused_before_it_starts():
    free, _ = torch.cuda.mem_get_info(DEVICE)
    with pytest.raises(ValueError, match="lower max_batch"):
        devices.memory_check(DEVICE, "a batch", free, "max_batch")
    problem = problems()["pursuit"].to(DEVICE)
    x = problem.sample_initial(1000, generator(0))
    candidates = torch.zeros(1000, 5, problem.num_agents, dtype=torch.long, device=DEVICE)
    samples = int(free // (1000 * 5 * 100)) + 1  # each trajectory takes more than 100 bytes
    with pytest.raises(ValueError, match="lower max_batch"):
        q_factors(problem, x, candidates, problem.base_policy(), samples=samples, truncation=3, max_batch=1 << 40)
