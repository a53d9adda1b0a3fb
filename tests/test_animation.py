"""The episode GIF draws any problem that returns a `Scene`, and none that does not."""

from pathlib import Path

import pytest
import torch
from PIL import Image

from marl_api.evaluation import evaluate
from marl_api.problems import Problem, Repair, TeamGame
from marl_api.problems.registry import build_problem
from marl_api.problems.scene import Scene
from marl_api.rollout import MultiagentRollout
from marl_api.training import animation
from train_helpers import CONFIGS, TINY, compose_train, train_in_process

PROBLEM_CONFIGS = sorted(path.stem for path in (Path(CONFIGS) / "problem").glob("*.yaml"))


def drawn(name: str) -> Problem:
    return build_problem(compose_train([f"problem={name}"]).problem)


@pytest.mark.quick
@pytest.mark.parametrize("name", PROBLEM_CONFIGS)
def test_every_state_of_an_episode_is_a_scene_inside_its_grid(name):
    problem = drawn(name)
    x0 = problem.initial_states(1, torch.Generator().manual_seed(0))[0]
    scene = problem.scene(x0)
    if scene is None:  # a team game's single state, a repair graph given by its edges: nothing to draw
        assert isinstance(problem, TeamGame) or (isinstance(problem, Repair) and problem.layout is None)
        return
    states = animation.episode(problem, problem.base_policy(), x0, seed=0, max_steps=6)
    for x in states:
        scene = problem.scene(x)
        rows, cols = scene.shape
        assert len(scene.agents) == problem.num_agents
        for cells in scene:
            if isinstance(cells, torch.Tensor) and len(cells):
                assert cells.dtype == torch.long and cells.shape[1] == 2
                assert (cells >= 0).all() and (cells[:, 0] < rows).all() and (cells[:, 1] < cols).all()


def test_a_gif_has_a_frame_a_stage_and_is_written_whole(tmp_path):
    problem = Repair(layout=(3, 4), robots=2, levels=3, deterioration=0.3)
    x0 = problem.initial_states(1, torch.Generator().manual_seed(0))[0]
    episodes = {"base": animation.episode(problem, problem.base_policy(), x0, seed=0, max_steps=5)}
    path = tmp_path / "episode.gif"
    animation.save_gif(problem, episodes, path)
    with Image.open(path) as gif:
        assert gif.format == "GIF" and gif.n_frames >= 2
    assert sorted(p.name for p in tmp_path.iterdir()) == ["episode.gif"]  # no partial file left


def test_the_scene_of_a_pursuit_state_holds_the_obstacles_and_only_the_surviving_evaders():
    problem = drawn("pursuit")
    x = problem.initial_states(1, torch.Generator().manual_seed(0))[0].clone()
    x[problem.n_pursuers] = -1  # the first evader caught
    scene = problem.scene(x)
    assert len(scene.targets) == problem.n_evaders - 1 and len(scene.obstacles) == len(problem.obstacles) > 0
    assert isinstance(scene, Scene) and scene.shape == (problem.x_size, problem.y_size)


def test_a_long_episode_is_drawn_in_at_most_max_frames(tmp_path):
    problem = drawn("pursuit")
    x0 = problem.initial_states(1, torch.Generator().manual_seed(0))[0]
    states = animation.episode(problem, problem.base_policy(), x0, seed=0, max_steps=300)
    assert len(states) > 2 * animation.MAX_FRAMES
    animation.save_gif(problem, {"base": states}, tmp_path / "episode.gif")
    with Image.open(tmp_path / "episode.gif") as gif:
        assert 2 <= gif.n_frames <= animation.MAX_FRAMES + 2


def test_the_evaluation_keeps_episode_0_as_the_gif_plays_it():
    """`ControllerResult.first_episode`: the states of episode 0 as the batched evaluation played it,
    the same as playing it alone (`animation.episode`), for a policy and a rollout controller."""
    problem = drawn("spiders_flies_small")
    x = problem.initial_states(12, torch.Generator().manual_seed(0))
    base = problem.base_policy()
    controllers = {"base": base, "base_multiagent": MultiagentRollout(problem, base, samples=2, truncation=3)}
    report = evaluate(problem, controllers, x, max_steps=40, seed=3)
    for name, controller in controllers.items():
        alone = animation.episode(problem, controller, x[0], seed=3, max_steps=40)
        assert torch.equal(report[name].first_episode, alone) and len(alone) > 2


def test_a_run_draws_the_episodes_its_last_evaluation_played(tmp_path, monkeypatch):
    """The GIF of a run whose last iteration kept its controllers plays no episode again."""
    replays = []
    monkeypatch.setattr(animation, "episode", lambda *args, **kwargs: replays.append(args))
    train_in_process(tmp_path / "run", [*TINY, "trainer.iterations=1", "trainer.keep_better=false"])
    assert replays == [] and (tmp_path / "run" / "episode.gif").stat().st_size > 0
