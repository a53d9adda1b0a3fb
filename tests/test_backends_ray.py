"""The Ray backend and distributed autonomous agents: on one local Ray instance with 2
CPUs, the improvement step (multiagent and reformulated), the value targets and the evaluation
equal the local backend's, whatever the number of workers or the chunk size, and so does a whole
training run; the long-lived workers receive the problem and the weights of mu^k once, though three
phases use them, and weights changed in place anew; a worker killed mid-iteration is replaced and
the result is unchanged; an unreachable cluster address is refused before Ray is started; a lost
cluster connection stops the run with a clear error and keeps its last checkpoint; one Ray actor an
agent decides as the in-process autonomous rollout, also after an agent's actor is killed and
restarted."""

from __future__ import annotations

import copy
import os
import signal
import socket
import shutil
import subprocess
import sys
import tempfile
import time
from contextlib import closing, suppress
from pathlib import Path
from types import SimpleNamespace

import pytest
import torch

ray = pytest.importorskip("ray", reason="Ray is not installed: pip install '.[ray]' (scripts/setup.sh does)")

from marl_api.backends import BackendError, LocalBackend  # noqa: E402
from marl_api.backends import ray as ray_backend  # noqa: E402
from marl_api.backends.ray import RayBackend  # noqa: E402
from marl_api.backends.ray_agents import RayAgents, autonomous_rollout  # noqa: E402
from marl_api.backends.shared import SharedPickles  # noqa: E402
from marl_api.training import setup, loop  # noqa: E402
from marl_api.problems.registry import build_problem  # noqa: E402
from marl_api.evaluation import evaluate  # noqa: E402
from marl_api.policies.networks import NetworkPolicy, PolicyNetwork, TerminalCost, ValueNetwork  # noqa: E402
from marl_api.rollout import MultiagentRollout  # noqa: E402
from marl_api.rollout.qfactors import Work  # noqa: E402
from marl_api.training import checkpoint  # noqa: E402
from marl_api.training import improve as improve_module  # noqa: E402
from marl_api.training.export import export_run  # noqa: E402
from marl_api.training.improve import Step, multiagent_controls, reformulated_controls, rollout_chunk  # noqa: E402
from marl_api.training.load import trained  # noqa: E402
from marl_api.training.sample import sample_states  # noqa: E402
from marl_api.training.value import cost_to_go  # noqa: E402
from train_helpers import (
    TINY,
    assert_same_state,
    compose_train,
    metrics,
    run_cli,
    train_in_process,  # noqa: E402
    without_timing,
)

VALUE = SimpleNamespace(samples=3, truncation=8)  # the value targets' settings
# (num_workers, chunk_size): one worker, two workers, chunks that cut across the trainer's chunks
LAYOUTS = [(1, 97), (2, 64), (2, None)]
RUN = [*TINY, "trainer.gif=false", "trainer.iterations=2", "trainer.revisit=0.5"]  # the second pass on Ray too


@pytest.fixture(scope="module", autouse=True)
def local_ray():
    ray.init(address="local", num_cpus=2, include_dashboard=False)
    ray.cloudpickle.register_pickle_by_value(sys.modules[__name__])  # the killing task, by value
    yield
    ray.shutdown()


@pytest.fixture(scope="module")
def setting():
    """A 4x4 grid with 2 spiders and 2 flies, 300 states sampled by the heuristic, a network base
    policy and value network (random weights: what workers receive each iteration)."""
    cfg = compose_train(TINY)
    problem = build_problem(cfg.problem)
    x = sample_states(problem, problem.base_policy(), 300, 100, 20, 0.1, torch.Generator().manual_seed(0))
    torch.manual_seed(0)
    base = NetworkPolicy(
        problem, PolicyNetwork(problem.num_agent_features, problem.num_agents, problem.num_controls, [16])
    )
    terminal_cost = TerminalCost(problem, ValueNetwork(problem.num_features, [16]))
    return cfg, problem, x, base, terminal_cost


def improve(setting, backend, rivals=()):
    """The improvement step's labels under its rule and each of `rivals`, and each rule's work."""
    cfg, problem, x, base, terminal_cost = setting
    works = [Work() for _ in range(1 + len(rivals))]
    step = Step(problem, base, cfg.rollout, terminal_cost, 128, backend)
    return multiagent_controls(step, x, torch.Generator().manual_seed(1), works, rivals), works


@pytest.mark.parametrize("num_workers, chunk_size", LAYOUTS)
def test_improvement_step_equals_local(setting, num_workers, chunk_size):
    rules_local, works_local = improve(setting, LocalBackend(), rivals=(2.0,))
    with closing(RayBackend(num_workers=num_workers, chunk_size=chunk_size)) as backend:
        rules_ray, works_ray = improve(setting, backend, rivals=(2.0,))
    for (u_local, q_local), (u_ray, q_ray) in zip(rules_local, rules_ray):
        assert torch.equal(u_local, u_ray) and torch.equal(q_local, q_ray)
    assert works_local == works_ray


def reformulate(setting, base, backend):
    cfg, problem, x, _, terminal_cost = setting
    work = Work()
    step = Step(problem, base, cfg.rollout, terminal_cost, 128, backend)
    [(targets, prefixes, _)] = reformulated_controls(step, x, 0.3, torch.Generator().manual_seed(6), [work])
    return targets, prefixes, work


@pytest.mark.parametrize("num_workers, chunk_size", LAYOUTS[:2])
def test_reformulated_improvement_step_equals_local(setting, num_workers, chunk_size):
    _, problem, x, _, _ = setting
    torch.manual_seed(1)
    network = PolicyNetwork(
        problem.num_agent_features, problem.num_agents, problem.num_controls, [16], reformulated=True
    )
    base = NetworkPolicy(problem, network)
    targets, prefixes, work = reformulate(setting, base, LocalBackend())
    with closing(RayBackend(num_workers=num_workers, chunk_size=chunk_size)) as backend:
        targets_ray, prefixes_ray, work_ray = reformulate(setting, base, backend)
    assert torch.equal(targets, targets_ray) and torch.equal(prefixes, prefixes_ray)
    assert work == work_ray
    assert not torch.equal(targets, prefixes)  # some prefixes explored


def test_the_problem_and_the_weights_of_mu_k_travel_once(setting):
    """The value targets, the improvement and the evaluation of one iteration on one backend: the
    problem's and mu^k's fingerprints stay the same through the phases (the driver's use of them
    does not change their pickles), they are put in the object store once and fetched at most once
    by each worker; the improvement again puts nothing new, but again after J~'s weights changed in
    place puts them (and equals the local backend's)."""
    cfg, problem, x, base, terminal_cost = setting
    terminal_cost = TerminalCost(problem, copy.deepcopy(terminal_cost.network))
    controllers = {
        "base": base,
        "multiagent": MultiagentRollout(problem, base, samples=2, truncation=4, terminal_cost=terminal_cost),
    }
    states = problem.initial_states(40, torch.Generator().manual_seed(3))
    keys = [SharedPickles().key(value) for value in (problem, base.network)]
    with closing(RayBackend(num_workers=2, chunk_size=64)) as backend:
        phases = [
            lambda: cost_to_go(problem, base, x, VALUE, torch.Generator().manual_seed(2), 4096, Work(), backend),
            lambda: improve(setting, backend),
            lambda: evaluate(problem, controllers, states, max_steps=20, seed=4, backend=backend),
        ]
        for phase in phases:
            phase()
            assert [SharedPickles().key(value) for value in (problem, base.network)] == keys
            assert [backend.puts[key] for key in keys] == [1, 1]
        fetches = backend.fetches()
        assert all(worker[key] <= 1 for worker in fetches for key in keys)
        assert sum(worker[keys[0]] for worker in fetches) >= 1
        puts = sum(backend.puts.values())
        multiagent_controls(
            Step(problem, base, cfg.rollout, terminal_cost, 128, backend), x, torch.Generator().manual_seed(1), [Work()]
        )
        assert sum(backend.puts.values()) == puts
        with torch.no_grad():
            terminal_cost.network.body[0].bias.add_(0.5)
        [(u_ray, _)] = multiagent_controls(
            Step(problem, base, cfg.rollout, terminal_cost, 128, backend), x, torch.Generator().manual_seed(1), [Work()]
        )
        assert backend.puts[SharedPickles().key(terminal_cost.network)] == 1
        assert sum(backend.puts.values()) > puts
    [(u_local, _)] = multiagent_controls(
        Step(problem, base, cfg.rollout, terminal_cost, 128, LocalBackend()),
        x,
        torch.Generator().manual_seed(1),
        [Work()],
    )
    assert torch.equal(u_ray, u_local)


@pytest.mark.quick
def test_using_a_problem_on_large_batches_leaves_its_pickle_unchanged():
    """Spiders and flies keeps scratch buffers of at least 65,536 entries between stages; they stay
    out of its pickle, so a backend does not send the problem again after the driver used it."""
    problem = build_problem(compose_train(TINY).problem)
    key = SharedPickles().key(problem)
    x = problem.initial_states(70_000, torch.Generator().manual_seed(0))
    w = problem.disturbance_from_uniform(torch.rand(len(x), *problem.disturbance_shape))
    problem.step(x, problem.base_policy()(x), w)
    assert problem._scratch_cache  # the buffers exist, on the driver
    assert SharedPickles().key(problem) == key


def test_value_targets_equal_local(setting):
    cfg, problem, x, base, _ = setting
    local = cost_to_go(problem, base, x, VALUE, torch.Generator().manual_seed(2), 4096, Work(), LocalBackend())
    with closing(RayBackend(num_workers=2, chunk_size=70)) as backend:
        on_ray = cost_to_go(problem, base, x, VALUE, torch.Generator().manual_seed(2), 4096, Work(), backend)
    assert torch.equal(local, on_ray)


def test_evaluation_equals_local(setting):
    cfg, problem, _, base, terminal_cost = setting
    controllers = {
        "base": base,
        "multiagent": MultiagentRollout(problem, base, samples=2, truncation=4, terminal_cost=terminal_cost),
    }
    states = problem.initial_states(40, torch.Generator().manual_seed(3))
    with closing(RayBackend(num_workers=2, chunk_size=16)) as backend:
        reports = [
            evaluate(problem, controllers, states, max_steps=20, seed=4, backend=b) for b in (LocalBackend(), backend)
        ]
    for name in controllers:
        a, b = (report[name] for report in reports)
        assert torch.equal(a.costs, b.costs)
        assert (a.terminated, a.q_factors_per_decision, a.agent_steps_per_decision) == (
            b.terminated,
            b.q_factors_per_decision,
            b.agent_steps_per_decision,
        )


def test_a_killed_worker_is_replaced_and_the_result_is_unchanged(setting, tmp_path, monkeypatch):
    [(u_local, _)], _ = improve(setting, LocalBackend())
    marker, victim = str(tmp_path / "killed"), setting[2][64]

    def killing_rollout_chunk(shared, chunk):
        """`rollout_chunk`, but the first try of the chunk that starts with `victim` kills its own
        worker process (SIGKILL) mid-iteration."""
        if torch.equal(chunk[0][0], victim) and not os.path.exists(marker):
            open(marker, "w").close()
            os.kill(os.getpid(), signal.SIGKILL)
        return rollout_chunk(shared, chunk)

    monkeypatch.setattr(improve_module, "rollout_chunk", killing_rollout_chunk)
    with closing(RayBackend(num_workers=2, chunk_size=64)) as backend:
        [(u_ray, _)], _ = improve(setting, backend)
    assert os.path.exists(marker), "no worker was killed"
    assert torch.equal(u_local, u_ray)


@pytest.fixture(scope="module")
def local_run(tmp_path_factory):
    """A two-iteration run on the local backend: its metrics and folder."""
    folder = tmp_path_factory.mktemp("local") / "run"
    return train_in_process(folder, RUN), folder


def test_a_training_run_on_ray_equals_the_local_run(local_run, tmp_path):
    local, folder = local_run
    on_ray = train_in_process(tmp_path / "ray", [*RUN, "backend=ray", "backend.chunk_size=150"])
    assert without_timing(local) == without_timing(on_ray)
    assert_same_state(checkpoint.load(folder / "iter_0001.pt"), checkpoint.load(tmp_path / "ray" / "iter_0001.pt"))


def test_distributed_autonomous_agents_decide_as_in_process(local_run, tmp_path):
    saved = checkpoint.load(local_run[1] / "iter_0001.pt")
    run = trained(saved)
    export_run(run.problem, run.policy_net, run.base, run.value_net, saved, tmp_path / "export")
    x = run.problem.initial_states(32, torch.Generator().manual_seed(5))
    in_process = autonomous_rollout(tmp_path / "export")
    agents = RayAgents(tmp_path / "export")
    try:
        assert torch.equal(agents.decide(x, 0), in_process.decide(x, 0))
        ray.kill(agents.actors[0], no_restart=False)  # agent 0's process dies; Ray restarts it
        assert torch.equal(agents.decide(x, 7), in_process.decide(x, 7))
    finally:
        agents.close()


@pytest.mark.parametrize("scheme", ["", "ray://"])
def test_an_unreachable_cluster_address_is_refused_before_ray_starts(scheme, monkeypatch):
    with socket.socket() as probe:  # a port that was free a moment ago: nothing listens there
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    address = f"{scheme}127.0.0.1:{port}"
    monkeypatch.setattr(ray, "is_initialized", lambda: False)  # as in a process without Ray
    monkeypatch.setattr(ray, "init", lambda *args, **kwargs: pytest.fail(f"ray.init was called with {address}"))
    with pytest.raises(BackendError, match=rf"backend.address='{address}'.*ray start --head.*backend.address=local"):
        RayBackend(address=address)


def test_agents_the_cluster_cannot_place_stop_with_a_clear_error(local_run, tmp_path):
    """Two agents asking for 2 CPUs each on the 2-CPU instance: at most one actor starts."""
    saved = checkpoint.load(local_run[1] / "iter_0001.pt")
    run = trained(saved)
    export_run(run.problem, run.policy_net, run.base, run.value_net, saved, tmp_path / "export")
    with pytest.raises(
        BackendError,
        match=r"only [01] of the 2 agents' actors, num_cpus=2 each, started within 5 s; "
        r"the cluster has 2 CPUs: give a smaller num_cpus \(e.g. 1\)",
    ):
        RayAgents(tmp_path / "export", num_cpus=2, start_seconds=5)


def test_a_lost_cluster_connection_stops_with_a_clear_error_and_keeps_the_checkpoint(tmp_path, monkeypatch):
    def lose_connection(*args, **kwargs):
        raise ray.exceptions.RaySystemError("connection to the GCS lost")

    overrides = [*RUN, "backend=ray"]
    cfg = compose_train(overrides)
    (tmp_path / "run").mkdir()
    cfg, problem, folder, state = setup.start(cfg, tmp_path / "run", overrides)
    with pytest.raises(BackendError, match=r"lost the connection .* iteration 1 stopped .*iter_0000\.pt"):
        loop.train(cfg, problem, folder, state, say=lambda text: monkeypatch.setattr(ray, "wait", lose_connection))
    assert [path.name for path in checkpoint.checkpoints(folder)] == ["iter_0000.pt"]
    assert checkpoint.load(folder / "iter_0000.pt")["iteration"] == 0


def wait_for(condition, seconds: float, what: str) -> None:
    deadline = time.monotonic() + seconds
    while not condition():
        if time.monotonic() > deadline:
            pytest.fail(f"{what} within {seconds:.0f} s")
        time.sleep(0.2)


def accepts(port: int) -> bool:
    try:
        socket.create_connection(("127.0.0.1", port), timeout=1).close()
        return True
    except OSError:
        return False


def test_a_head_node_killed_mid_run_leaves_a_checkpoint_that_resumes(tmp_path):
    """A real head node (`ray start --head --block`, in a process group of its own, with a Ray
    folder of its own so that nothing else on the machine finds it) has all its processes killed
    while `marl-train backend=ray backend.address=host:port`, on the same machine, runs iteration 1.
    Ray then ends the driver process itself (its node's object store is gone: no Python handler
    runs, so no BackendError can be raised); the run stops with the first iteration's checkpoint
    and metrics intact, and resuming it on the local backend completes the run."""
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    ray_dir = tempfile.mkdtemp(prefix="rt", dir="/tmp")  # short: Ray's socket paths live in it
    head = subprocess.Popen(
        [
            str(Path(sys.executable).with_name("ray")),
            "start",
            "--head",
            "--block",
            f"--port={port}",
            "--num-cpus=2",
            "--include-dashboard=false",
            "--disable-usage-stats",
            f"--temp-dir={ray_dir}",
        ],
        start_new_session=True,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    run, log = tmp_path / "run", tmp_path / "trainer.log"
    trainer = None
    try:
        wait_for(lambda: accepts(port), 120, "the head node did not start")
        with log.open("w") as out:
            trainer = subprocess.Popen(
                [
                    sys.executable,
                    "-m",
                    "marl_api.cli.train",
                    *RUN,
                    "trainer.iterations=3",
                    "trainer.states=2000",
                    "backend=ray",
                    f"backend.address=127.0.0.1:{port}",
                    f"hydra.run.dir={run}",
                ],
                cwd=tmp_path,
                stdout=out,
                stderr=subprocess.STDOUT,
            )
        wait_for(lambda: first_iteration_written(run) or trainer.poll() is not None, 300, "no first iteration")
        kill_group(head)
        trainer.wait(timeout=300)
    finally:
        if trainer is not None and trainer.poll() is None:
            trainer.kill()
        kill_group(head)
        head.wait()
        shutil.rmtree(ray_dir, ignore_errors=True)
    assert trainer.returncode != 0, log.read_text()
    assert [path.name for path in checkpoint.checkpoints(run)] == ["iter_0000.pt"]
    first = metrics(run)
    resumed = run_cli([f"resume={run}", "backend=local"], tmp_path)
    assert resumed.returncode == 0, resumed.stdout
    assert [path.name for path in checkpoint.checkpoints(run)] == ["iter_0000.pt", "iter_0001.pt", "iter_0002.pt"]
    assert metrics(run)[:1] == first and len(metrics(run)) == 3


def first_iteration_written(run: Path) -> bool:
    """Iteration 0's checkpoint and metrics line are there (both are written atomically)."""
    return (run / "iter_0000.pt").exists() and (run / "metrics.jsonl").exists()


def kill_group(process: subprocess.Popen) -> None:
    """SIGKILL to the process group that `process` leads (it may have ended already)."""
    with suppress(ProcessLookupError):
        os.killpg(process.pid, signal.SIGKILL)


def test_workers_the_cluster_cannot_place_stop_with_a_clear_error():
    """The local instance has 2 CPUs and a worker holds one for its life: a third never starts."""
    with pytest.raises(
        BackendError,
        match=r"only [0-2] of backend.num_workers=3 Ray workers, one CPU each, started "
        r"within 5 s; the cluster has 2 CPUs: lower backend.num_workers",
    ):
        RayBackend(num_workers=3, start_seconds=5)
    with closing(RayBackend(num_workers=2)) as backend:  # the CPUs are free again
        assert backend.map(echo, {"value": 1}, [0, 1]) == [(1, 0), (1, 1)]


def test_a_shared_object_lost_from_the_object_store_stops_with_a_clear_error():
    """The shared value's pickle is owned by a process that then dies (as when its node does),
    and the workers no longer hold its object: the chunk cannot fetch it."""
    with closing(RayBackend(num_workers=2)) as backend:
        pickles = SharedPickles()
        key = pickles.key(1)
        owner = Owner.options(num_cpus=0).remote()
        (lost,) = ray.get(owner.put.remote(pickles.pickles[key]))
        ray.kill(owner)
        backend.refs[key] = lost
        for worker in backend.workers:
            ray.kill(worker, no_restart=True)
        backend.workers = [ray_backend.remote_worker.remote() for _ in backend.workers]  # empty caches
        with pytest.raises(BackendError, match="lost its connection to the objects .*OwnerDiedError"):
            backend.map(echo, {"value": 1}, [0])


@ray.remote
class Owner:
    """Owns what it puts in the object store."""

    def put(self, value) -> list:
        return [ray.put(value)]  # in a list: the caller gets the ref, not the value


def echo(shared: dict, chunk):
    """A backend task: the shared value and the chunk."""
    return shared["value"], chunk
