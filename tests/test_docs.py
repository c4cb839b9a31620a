"""The documentation site (docs/): generated env pages agree with the code, every section
of the README has a page, the tutorials run, and the site builds with warnings as errors
and no broken internal link (the build is `slow`: CI runs it in a step of its own)."""

from __future__ import annotations

import re
import shlex
import shutil
import subprocess
import sys
from html.parser import HTMLParser
from pathlib import Path
from urllib.parse import unquote, urlsplit

import pytest

ROOT = Path(__file__).resolve().parent.parent
DOCS = ROOT / "docs"
sys.path.insert(0, str(DOCS / "_ext"))

import env_pages  # noqa: E402

#: every section of the README as it was at 3b3d209 (890 lines), and the page that now
#: holds it; the README keeps a short version and links here
README_SECTIONS = {
    "Two commands on a fresh machine (Python ≥ 3.10)": "guide/install.md",
    "Tested versions": "guide/install.md",
    "The simulator in five lines": "guide/simulator.md",
    "The controller": "guide/controller.md",
    "The Gymnasium environments": "guide/environments.md",
    "Use it from your RL library": "guide/rl-libraries.md",
    "Residual agents": "guide/residual-agents.md",
    "Judged on the task (issue 29)": "results/task-metrics.md",
    "Campaigns: several seeds, intervals, per-payload curves": "results/campaigns.md",
    "Under hidden Coulomb friction (one run per id, not a campaign)": "results/friction.md",
    # added after 3b3d209 (issue 31)
    "Walls that are not where the controller thinks (issue 31, parts 1–2)":
        "results/geometry.md",
    "Controller baselines": "results/baselines.md",
    "Reproduction of the paper's §8": "results/reproduction.md",
    "Choices where the paper is silent": "design/choices.md",
    "Speed": "guide/speed.md",
    "Layout": "guide/layout.md",
}
TUTORIALS = ["first-env", "analytic-controller", "training-residual", "reproduce-paper"]


def _blocks(text: str, lang: str) -> list[str]:
    return re.findall(rf"```{lang}\n(.*?)```", text, flags=re.S)


# -- generated pages ------------------------------------------------------------------------
@pytest.mark.parametrize("env_id", ["Complementarity/TwoLinkFloor-v0",
                                    "Complementarity/TwoLinkCorner-v0",
                                    "Complementarity/ThreeLinkCorner-v0"])
def test_env_page_spaces_are_the_envs(env_id):
    import gymnasium as gym

    import envs  # noqa: F401

    env = gym.make(env_id)
    act, obs = env_pages.spaces_of(env_id)
    assert act == env.action_space and obs == env.observation_space
    env.close()
    page = env_pages.render(env_id)
    assert f"| Action Space | `{act}` |" in page
    assert f"| Observation Space | `{obs}` |" in page
    positions = [page.index(f"\n## {s}\n") for s in env_pages.SECTIONS]
    assert positions == sorted(positions)
    rows = [r for r in page.splitlines() if re.match(r"^\| \d+(–\d+)? \| `", r)]
    assert int(rows[-1].split("|")[1].split("–")[-1]) == obs.shape[0] - 1


def test_env_pages_cover_every_registered_id(tmp_path):
    import envs

    (tmp_path / env_pages.OUT_DIR).mkdir()
    written = env_pages.write_pages(tmp_path)
    assert sorted(p.stem for p in written) == sorted(env_pages.page_name(i)
                                                     for i in envs.ENV_IDS)


def test_the_docstring_preprocessor_escapes_markup_and_keeps_literals():
    out = env_pages.plain_docstring(["a |det J| b ``|x|``", "name: text", "    hanging",
                                     "next: x", "* ``a", "  b``", "end"])
    assert out[0] == "a \\|det J\\| b ``|x|``"
    assert out[1:5] == ["name: text", "", "    hanging", ""]
    assert out[5:8] == ["next: x", "* ``a", "  b``"]


# -- the README's sections and the draft ----------------------------------------------------
@pytest.mark.parametrize("heading", list(README_SECTIONS))
def test_every_readme_section_has_a_page(heading):
    page = DOCS / README_SECTIONS[heading]
    assert page.exists(), page
    assert re.search(rf"^#+ {re.escape(heading)}$", page.read_text(), flags=re.M), (
        f"{page} has no heading {heading!r}")


def test_the_readme_is_short_and_its_links_exist():
    """Issue 33: the README fits on a screen (at most 150 lines); everything else is on
    the site, and every file it links to exists (test_repo checks its commands)."""
    readme = (ROOT / "README.md").read_text()
    assert len(readme.splitlines()) <= 150
    for link in re.findall(r"\]\(([^)#:]+)", readme):
        assert (ROOT / link).exists(), link


# -- tutorials ------------------------------------------------------------------------------
def _parser_of(argv: list[str]):
    """The argparse parser of a documented command and its arguments."""
    if argv[:2] == ["python", "train.py"]:
        from agents.training import build_parser

        return build_parser(), argv[2:]
    assert argv[:2] == ["python", "-m"], argv
    module, args = argv[2], argv[3:]
    if module in ("experiments.reproduce", "controllers.reproduce"):
        from experiments.reproduce import build_parser
    elif module == "controllers.evaluate":
        from controllers.evaluate import build_parser
    elif module == "agents.campaign":
        from agents.campaign import build_parser
    elif module == "agents.datasets":
        from agents.datasets import build_parser
    elif module == "agents.evaluate":
        return None, args
    else:
        raise AssertionError(f"a tutorial runs {module!r}, which this test does not know")
    return build_parser(), args


@pytest.mark.parametrize("page", TUTORIALS + ["../guide/datasets"])
def test_tutorial_commands_parse(page):
    text = (DOCS / "tutorials" / f"{page}.md").read_text()
    commands = [line for block in _blocks(text, "bash") for line in block.splitlines()
                if line.strip()]
    assert commands or page == "first-env"
    for command in commands:
        parser, args = _parser_of(shlex.split(command))
        if parser is not None:
            parser.parse_args(args)  # SystemExit (a failure) on an unknown option


@pytest.mark.parametrize("page", ["first-env", "analytic-controller"])
def test_tutorial_python_runs(page):
    code = "\n".join(_blocks((DOCS / "tutorials" / f"{page}.md").read_text(), "python"))
    namespace: dict = {}
    exec(compile(code, f"docs/tutorials/{page}.md", "exec"), namespace)


# -- the build ------------------------------------------------------------------------------
class _Links(HTMLParser):
    def __init__(self):
        super().__init__()
        self.hrefs: list[str] = []
        self.ids: set[str] = set()

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        if a.get("id"):
            self.ids.add(a["id"])
        for key in ("href", "src"):
            if a.get(key) and tag in ("a", "img", "link", "script"):
                self.hrefs.append(a[key])


def broken_local_links(html_dir: Path) -> list[str]:
    """Every local ``href``/``src`` of the built site whose file, or whose ``#anchor`` in
    that file, does not exist."""
    pages: dict[Path, _Links] = {}
    for f in html_dir.rglob("*.html"):
        p = _Links()
        p.feed(f.read_text(errors="replace"))
        pages[f.resolve()] = p
    broken = []
    for f, p in pages.items():
        for href in p.hrefs:
            parts = urlsplit(href)
            if parts.scheme or parts.netloc or href.startswith(("mailto:", "javascript:")):
                continue
            target = (f.parent / unquote(parts.path)).resolve() if parts.path else f
            if target.is_dir():
                target = target / "index.html"
            if not target.exists():
                broken.append(f"{f.relative_to(html_dir.resolve())}: {href}")
            elif (parts.fragment and target.suffix == ".html"
                  and unquote(parts.fragment) not in pages[target].ids):
                broken.append(f"{f.relative_to(html_dir.resolve())}: {href} (no anchor)")
    return broken


def test_the_link_checker_finds_a_broken_link(tmp_path):
    (tmp_path / "a.html").write_text('<a href="b.html#x">b</a><a href="a.html#top">a</a>'
                                     '<p id="top"></p><a href="missing.html">m</a>')
    (tmp_path / "b.html").write_text('<p id="y"></p>')
    assert broken_local_links(tmp_path) == ["a.html: b.html#x (no anchor)",
                                            "a.html: missing.html"]


@pytest.mark.slow
def test_site_builds_with_warnings_as_errors_and_no_broken_link(tmp_path):
    pytest.importorskip("sphinx", reason="the docs extra: pip install -e '.[docs]'")
    pytest.importorskip("myst_parser")
    pytest.importorskip("furo")
    out = tmp_path / "html"
    cmd = [sys.executable, "-m", "sphinx", "-W", "--keep-going", "-b", "html",
           "-d", str(tmp_path / "doctrees"), str(DOCS), str(out)]
    run = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT)
    assert run.returncode == 0, run.stdout[-3000:] + run.stderr[-5000:]
    assert broken_local_links(out) == []
    pages = [p for p in out.rglob("*.html") if p.name not in ("genindex.html", "search.html")]
    assert len(pages) > 40
    for name in ("TwoLinkFloor-v0", "TwoLinkCorner-v0", "ThreeLinkCorner-v0"):
        assert (out / "environments" / f"{name}.html").exists()
    shutil.rmtree(out)
