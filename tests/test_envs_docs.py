"""The environment's docstring is its spec: its tables must agree with the code."""

from __future__ import annotations

import ast
import dataclasses
import re

from envs import ComplementarityArmEnv, EnvConfig
from envs.config import ACTION_SCALES
from envs.core import observation_layout


def _table(section: str) -> list[list[str]]:
    doc = ComplementarityArmEnv.__doc__
    body = doc.split(f"## {section}")[1].split("\n    ## ")[0]
    rows = [line.strip() for line in body.splitlines() if line.strip().startswith("|")]
    cells = [[c.strip() for c in r.strip("|").split("|")] for r in rows]
    return [c for c in cells[2:]]  # skip the header and the |---| line


def test_docstring_sections_in_gymnasium_order():
    doc = ComplementarityArmEnv.__doc__
    order = ["Description", "Action Space", "Observation Space", "Rewards", "Starting State",
             "Episode End", "Arguments", "Version History"]
    positions = [doc.index(f"## {s}") for s in order]
    assert positions == sorted(positions)


def test_arguments_table_lists_every_option_with_its_default():
    rows = {r[0]: r[1] for r in _table("Arguments")}
    fields = {f.name: f.default for f in dataclasses.fields(EnvConfig)}
    assert set(rows) == set(fields), set(rows) ^ set(fields)
    for name, default in fields.items():
        assert ast.literal_eval(rows[name]) == default, name


def test_action_scale_table_matches_the_code():
    rows = _table("Action Space")[3:]  # after the mode table
    seen = {}
    for r in rows:
        if len(r) == 3 and r[0] in ACTION_SCALES:
            seen[r[0]] = (ast.literal_eval(r[1]), ast.literal_eval(r[2]))
    assert seen == {k: (v["residual"], v["torque"]) for k, v in ACTION_SCALES.items()}


def test_observation_table_matches_the_layout():
    doc_parts = []
    for r in _table("Observation Space"):
        doc_parts += [re.sub(r" \(E\)$", "", p.strip()) for p in r[0].split(",")]
    cfg = EnvConfig(observe_integral=True, observe_history=3, observe_params=True)
    names = [name for name, _, _ in observation_layout(cfg)]
    assert doc_parts == names
    d = sum(size for _, size, _ in observation_layout(EnvConfig()))
    assert d == 7 * 2 + 2 * 1 + 8  # "d = 7n + 2m + 8 for the defaults"


def test_mismatch_row_lists_every_preset():
    from envs.config import MISMATCH_PRESETS

    doc = ComplementarityArmEnv.__doc__
    line = doc.split("Mismatch presets (`envs.config.MISMATCH_PRESETS`):")[1].split(".\n")[0]
    listed = set(re.findall(r'"(\w+)"', line))
    assert listed == set(MISMATCH_PRESETS), listed ^ set(MISMATCH_PRESETS)
