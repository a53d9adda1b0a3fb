"""`docs/extending.md` runs as written: its first Python block saved as `pickers.py`, then every
other block in order, in a fresh folder; each prints what the guide says it shows."""

import re
import sys
from pathlib import Path

import torch

GUIDE = Path(__file__).resolve().parents[1] / "docs" / "extending.md"
BLOCKS = re.findall(r"```python\n(.*?)```", GUIDE.read_text(), flags=re.S)


def test_the_guide_runs_from_problem_to_deployed_agents(tmp_path, monkeypatch, capsys):
    assert BLOCKS[0].startswith("# pickers.py\n") and len(BLOCKS) == 5
    (tmp_path / "pickers.py").write_text(BLOCKS[0])
    monkeypatch.chdir(tmp_path)
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.delitem(sys.modules, "pickers", raising=False)
    torch.set_num_threads(1)
    outputs = []
    for index, block in enumerate(BLOCKS[1:], start=1):
        exec(compile(block, f"docs/extending.md python block {index}", "exec"), {})
        outputs.append(capsys.readouterr().out)
    assert "the contract holds" in outputs[0]
    assert "multiagent" in outputs[1] and "autonomous" in outputs[1]
    assert [line.split()[0] for line in outputs[2].strip().splitlines()[-3:]] == ["0", "1", "2"]
    assert (tmp_path / "checkpoints" / "pickers" / "episode.gif").read_bytes()[:3] == b"GIF"  # Pickers.scene
    assert "autonomous" in outputs[3] and "the export's policy is the run's: True" in outputs[3]
    assert (tmp_path / "exports" / "pickers" / "metadata.json").is_file()
