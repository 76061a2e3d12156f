"""docs/api.md and docs/shield.md: every python block runs as written (the SB3 snippet trains PPO for a few
steps) and prints what it says; the documentation's relative links point at files that exist."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]

def _blocks(doc: str) -> list[str]:
    return re.findall(r"^```python\n(.*?)^```", (REPO / doc).read_text(), flags=re.S | re.M)


# what each block prints, in order: facts its comments state (collision-free shields and planners, shapes, spaces)
API_EXPECTED = [
    r"Dict\('goals': Box\(row 0\.\.11, col 0\.\.11, \(8, 2\), int64\), 'map': Box\(0\.0, 1\.0, \(4, 12, 12\), float32\), "
    r"'positions': Box\(row 0\.\.11, col 0\.\.11, \(8, 2\), int64\)\)\n-\d+\.0 0\.0\n",
    r"Box\(obstacles, agents, goal in \[0, 1\]; cost_to_go in \[-1, 1\], \(4, 7, 7\), float32\) Discrete\(5\)\n"
    r"\{'agent_0': -?[\d.]+, 'agent_1': -?[\d.]+, 'agent_2': -?[\d.]+, 'agent_3': -?[\d.]+\} [01]\.0\n",
    r"\(5, 12, 12\)\nrailgun-shield \{.*'a_collisions': 0, .*\}\npibt \{.*'a_collisions': 0, .*\}\nlacam solved \d+\n",
    r"6 \['lacam', 'pibt', 'railgun-shield'\]\n\{'checkpoint': 'shipped', 'temperature': 0\.5, 'patience': 3, "
    r"'distance_weight': 8\.0, 'algo_seed': 0\}\n",  # (the one-shot MAPF default, resolved and stored)
    r"\(8,\) True\n",
]
SHIELD_EXPECTED = [
    r"plain CS-PIBT \{.*'a_collisions': 0, .*\}\ndefault shield \{.*'a_collisions': 0, .*\}\n",
]
BLOCKS = [("docs/api.md", code, want) for code, want in zip(_blocks("docs/api.md"), API_EXPECTED)] + \
         [("docs/shield.md", code, want) for code, want in zip(_blocks("docs/shield.md"), SHIELD_EXPECTED)]


def test_every_block_has_its_expected_output():
    assert len(_blocks("docs/api.md")) == len(API_EXPECTED) and len(_blocks("docs/shield.md")) == len(SHIELD_EXPECTED)


@pytest.mark.parametrize("index", range(len(BLOCKS)))
def test_doc_block_runs_as_written(index):
    doc, code, expected = BLOCKS[index]
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")]),
           "OMP_NUM_THREADS": "1"}
    proc = subprocess.run([sys.executable, "-c", code], cwd=REPO, env=env, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, f"a python block of {doc} failed:\n{code}\n{proc.stderr[-3000:]}"
    assert re.fullmatch(expected, proc.stdout), proc.stdout


@pytest.mark.parametrize("doc", ["README.md", *sorted(p.relative_to(REPO).as_posix() for p in (REPO / "docs").glob("*.md"))])
def test_relative_links_point_at_existing_files(doc):
    text = (REPO / doc).read_text()
    for target in re.findall(r"\]\(([^)#\s]+)(?:#[^)]*)?\)", text):
        if "://" in target:
            continue
        assert (REPO / doc).parent.joinpath(target).exists(), f"{doc} links to missing {target}"
