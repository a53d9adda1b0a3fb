"""An animated GIF of one evaluation episode of the final controllers, for a problem that draws
its states (`Problem.scene`: the shipped grids and lines, a user's problem that defines it).

The episode is evaluation episode 0: the evaluation keeps its states (`first_episode`), and
`episode` plays it again from its initial state and disturbance stream, a rollout controller with
the same generator, so the frames show what the evaluation scored.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import torch  # noqa: E402
from matplotlib.animation import FuncAnimation, PillowWriter  # noqa: E402

from marl_api.episodes import play  # noqa: E402
from marl_api.evaluation import episode_disturbances  # noqa: E402
from marl_api.policies import as_controller  # noqa: E402
from marl_api.training.checkpoint import write_atomic  # noqa: E402

MAX_FRAMES = 120


def episode(problem, controller, x0: torch.Tensor, seed: int, max_steps: int) -> torch.Tensor:
    """`[T + 1, *state_shape]`: the states of evaluation episode 0 from `x0`, until it terminates
    or `max_steps` pass (what the evaluation keeps of it, `ControllerResult.first_episode`)."""
    states = [x0]
    play(
        problem,
        as_controller(controller),
        x0.unsqueeze(0),
        episode_disturbances(problem, seed, torch.arange(1, device=x0.device)),
        max_steps,
        torch.Generator().manual_seed(seed),
        stage=lambda t, index, x, u, after, g: states.append(after[0]),
    )
    return torch.stack(states)


def save_gif(problem, episodes: dict[str, torch.Tensor], path: Path, fps: int = 3) -> None:
    """One panel a controller, its episode's states `[T + 1, *state_shape]`, each frame the
    state's `problem.scene(x)`: agents as coloured discs, targets as black crosses, obstacles
    grey; at most `MAX_FRAMES` frames (then every k-th stage). Written to a temporary file, then
    renamed."""
    scenes = {name: [problem.scene(x) for x in states] for name, states in episodes.items()}
    rows, cols = next(iter(scenes.values()))[0].shape
    figure, axes = plt.subplots(1, len(scenes), figsize=(3.2 * len(scenes), 3.4 * max(rows / cols, 0.3)), squeeze=False)
    stages = max(len(states) for states in scenes.values())
    stride = -(-stages // MAX_FRAMES)  # long episodes (pursuit's 500 stages) show every stride-th stage

    def draw(frame: int):
        t = frame * stride
        for axis, (name, states) in zip(axes[0], scenes.items()):
            scene = states[min(t, len(states) - 1)]
            axis.clear()
            axis.set_xlim(-0.5, cols - 0.5)
            axis.set_ylim(rows - 0.5, -0.5)
            axis.set_xticks([c - 0.5 for c in range(cols + 1)])  # grid lines between the cells
            axis.set_yticks([r - 0.5 for r in range(rows + 1)])
            axis.tick_params(labelbottom=False, labelleft=False, length=0)
            axis.grid(True, linewidth=0.5)
            axis.set_aspect("equal")
            axis.scatter(scene.obstacles[:, 1], scene.obstacles[:, 0], marker="s", color="0.7", s=60)
            axis.scatter(scene.targets[:, 1], scene.targets[:, 0], marker="x", color="black", s=50)
            axis.scatter(
                scene.agents[:, 1], scene.agents[:, 0], c=range(len(scene.agents)), cmap="tab10", vmin=0, vmax=9, s=120
            )
            axis.set_title(f"{name}: stage {min(t, len(states) - 1)}", fontsize=9)

    animation = FuncAnimation(figure, draw, frames=-(-stages // stride) + 2)
    try:
        write_atomic(path, lambda tmp: animation.save(str(tmp), writer=PillowWriter(fps=fps)))
    finally:
        plt.close(figure)
