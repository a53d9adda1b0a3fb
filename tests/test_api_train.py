"""`marl_api.train` from Python leaves the run folder `marl-train` leaves: its `train.log` too, and
one line instead of a GIF for a problem that has no picture."""

from __future__ import annotations

import marl_api
from marl_api.problems import TeamGame

SMALL = [
    "trainer=smoke",
    "trainer.iterations=1",
    "trainer.states=200",
    "trainer.trajectories=50",
    "trainer.policy_episodes=50",
    "eval.episodes=20",
    "progress=false",
]


def test_marl_api_train_writes_train_log_and_says_when_there_is_no_gif(tmp_path):
    said = []
    marl_api.train(TeamGame(costs=[[1.0, 2.0], [2.0, 0.0]], base=[0, 0]), tmp_path / "run", SMALL, say=said.append)
    log = (tmp_path / "run" / "train.log").read_text()
    assert "[marl_api.training.loop][INFO] - iteration 0: sample phase done" in log
    assert "no episode.gif: TeamGame has no scene() to draw" in said[-1]
    assert not (tmp_path / "run" / "episode.gif").exists()
