"""Repository meta-tests: the README's commands and examples stay true."""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
README = (ROOT / "README.md").read_text()


def _bash_blocks(text: str) -> list[str]:
    return [b.strip() for b in re.findall(r"```bash\n(.*?)```", text, flags=re.S)]


def _python_blocks(text: str) -> list[str]:
    return re.findall(r"```python\n(.*?)```", text, flags=re.S)


def test_readme_gives_exactly_two_commands():
    blocks = _bash_blocks(README)
    assert len(blocks) == 2, f"README must give a new user exactly two commands, got {blocks}"
    assert "controllers.evaluate" in blocks[0]
    assert "pytest" in blocks[1]


def test_ci_runs_the_readme_test_command():
    test_cmd = _bash_blocks(README)[1]
    ci = (ROOT / ".ci" / "run").read_text().splitlines()
    assert test_cmd in [line.strip() for line in ci], (
        f".ci/run must run the README's test command verbatim: {test_cmd!r}")


def test_readme_simulator_example_runs():
    code = _python_blocks(README)[0]
    namespace: dict = {}
    exec(compile(code, "README.md", "exec"), namespace)
    sim = namespace["sim"]
    assert sim.t > 0.0 and all(abs(x) < 1e3 for x in sim.theta)


def test_readme_gym_example_runs():
    code = next(b for b in _python_blocks(README) if "gym.make(" in b)
    namespace: dict = {}
    exec(compile(code, "README.md", "exec"), namespace)
    assert namespace["obs"].shape == namespace["env"].observation_space.shape


def test_layering_envs_import_no_torch_or_sb3():
    for f in (ROOT / "envs").glob("*.py"):
        text = f.read_text()
        for banned in ("import torch", "stable_baselines3", "from agents", "import agents"):
            assert banned not in text, f"envs/{f.name} must not import {banned!r}"


def test_layering_sim_and_controllers_import_no_gym_or_torch():
    for pkg in ("sim", "controllers"):
        for f in (ROOT / pkg).glob("*.py"):
            text = f.read_text()
            for banned in ("import gymnasium", "import torch", "stable_baselines3",
                           "from envs", "from agents", "import envs", "import agents"):
                assert banned not in text, f"{f.name} must not import {banned!r}"
        if pkg == "sim":
            for f in (ROOT / pkg).glob("*.py"):
                assert "from controllers" not in f.read_text(), f"sim/{f.name} imports up"


def test_ruff_is_clean():
    """The rule set in pyproject.toml holds for the whole tree (ruff is a dev dependency)."""
    import shutil
    import subprocess
    import sys

    ruff = shutil.which("ruff")
    cmd = [ruff] if ruff else [sys.executable, "-m", "ruff"]
    out = subprocess.run([*cmd, "check", str(ROOT)], capture_output=True, text=True)
    assert out.returncode == 0, out.stdout + out.stderr


def test_ci_tests_the_floors_that_pyproject_declares():
    """.ci/run runs .ci/floors, which installs the lowest versions that pyproject.toml
    allows, and the README's table of tested versions gives those floors."""
    ci = [line.strip() for line in (ROOT / ".ci" / "run").read_text().splitlines()]
    assert "bash .ci/floors" in ci
    floors = (ROOT / ".ci" / "floors").read_text()
    assert "--resolution lowest-direct -e ." in floors
    assert "python -m controllers.evaluate --cycles 1" in README
    assert '"$py" -m controllers.evaluate --cycles 1' in floors
    deps = re.findall(r'^\s*"([a-z]+)>=([0-9.]+)', (ROOT / "pyproject.toml").read_text()
                      .split("dependencies = [", 1)[1].split("]", 1)[0], flags=re.M)
    assert {name for name, _ in deps} == {"numpy", "scipy", "numba", "gymnasium",
                                          "matplotlib"}
    section = README.split("### Tested versions", 1)[1].split("\n#", 1)[0]
    for name, floor in deps:
        row = re.search(rf"^\| {name} \| ([0-9.]+)", section, flags=re.M)
        assert row, f"README's 'Tested versions' table has no row for {name}"
        tested = row.group(1).split(".")
        assert tested[:2] == floor.split(".")[:2], (
            f"{name}: pyproject.toml's floor is {floor}, the README's table says {row.group(1)}")
