"""The documentation's front doors: docs/cli.md is the parser's own --help (tools/cli_reference.py),
and every relative link, anchor and image of README.md and docs/ resolves (tools/doc_links.py)."""
import importlib.util
import io
import os
import subprocess
import sys
from contextlib import redirect_stdout
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[3]
REGENERATE = "run `python tools/cli_reference.py` to regenerate docs/cli.md"


def _tool(name):
    spec = importlib.util.spec_from_file_location(name, ROOT / "tools" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module          # dataclasses look their module up
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def cli_reference():
    return _tool("cli_reference")


@pytest.fixture(scope="module")
def doc_links():
    return _tool("doc_links")


def _help_in_process(parser, words):
    """What `chutescope WORDS --help` prints, through parse_args as the command line runs it."""
    out = io.StringIO()
    with redirect_stdout(out), pytest.raises(SystemExit) as exit_:
        parser.parse_args([*words, "--help"])
    assert exit_.value.code == 0
    return out.getvalue()


def _bench_help_in_process(name):
    """What `chutescope bench NAME --help` prints, through the command line's main()."""
    from chutescope.cli.main import main

    out = io.StringIO()
    with redirect_stdout(out), pytest.raises(SystemExit) as exit_:
        main(["bench", name, "--help"])
    assert exit_.value.code == 0
    return out.getvalue()


def _bench_names():
    """The benchmarks `bench` dispatches to a parser of their own (`keys` has none)."""
    from chutescope.cli.commands.bench import BENCHES

    return [name for name, spec in BENCHES.items() if spec is not None]


def test_cli_reference_matches_help(cli_reference, monkeypatch):
    doc = (ROOT / "docs" / "cli.md").read_text()
    in_doc = cli_reference.sections(doc)
    monkeypatch.setenv("COLUMNS", str(cli_reference.COLUMNS))
    monkeypatch.setenv("NO_COLOR", "1")
    parser = cli_reference.build_parser()
    helps = {}
    for words, _ in cli_reference.commands(parser):
        helps[words] = _help_in_process(parser, words)
        if words == ("bench",):     # the benchmarks' parsers are reached through `bench NAME --help`
            helps.update({("bench", name): _bench_help_in_process(name) for name in _bench_names()})
    assert len(helps) > 20 and ("synth", "uplook") in helps and ("take", "init") in helps   # the walk went down
    assert ("bench", "fea-align") in helps and "usage: chutescope bench fea-align" in helps[("bench", "fea-align")]
    titles = {cli_reference.title(words): text for words, text in helps.items()}
    stale = sorted(t for t in titles if in_doc.get(t) != titles[t]) + sorted(set(in_doc) - set(titles))
    assert not stale, f"docs/cli.md differs from --help for {', '.join(stale)}: {REGENERATE}"
    assert doc == cli_reference.render(helps), f"docs/cli.md's title or contents are stale: {REGENERATE}"

    # what a user sees (bin/chutescope runs `python -m chutescope.cli`) is the in-process text
    for words in (("track",), ("synth", "uplook")):
        env = {**os.environ, "COLUMNS": str(cli_reference.COLUMNS), "NO_COLOR": "1"}
        res = subprocess.run([sys.executable, "-m", "chutescope.cli", *words, "--help"], cwd=ROOT, env=env,
                             capture_output=True, text=True, timeout=120)
        assert res.returncode == 0, res.stderr
        assert res.stdout == helps[words], f"`chutescope {' '.join(words)} --help` differs: {REGENERATE}"


def test_cli_reference_check_reports_a_stale_file(cli_reference, tmp_path, capsys):
    stale = tmp_path / "cli.md"
    stale.write_text((ROOT / "docs" / "cli.md").read_text().replace("usage: chutescope track", "usage: old"))
    assert cli_reference.main(["--check", "--output", str(stale)]) == 1
    out = capsys.readouterr()
    assert "-usage: old" in out.out and "+usage: chutescope track" in out.out
    assert "python tools/cli_reference.py" in out.err


def test_links_resolve(doc_links):
    files = doc_links.markdown_files(ROOT)
    assert ROOT / "README.md" in files and ROOT / "docs" / "cli.md" in files
    broken = doc_links.check(ROOT, files)
    assert not broken, "broken links:\n" + "\n".join(map(str, broken))


def test_the_link_checker_catches_broken_links(doc_links, tmp_path):
    (tmp_path / "docs").mkdir()
    (tmp_path / "docs" / "good.png").write_bytes(b"\x89PNG\r\n\x1a\n" + bytes(32))
    (tmp_path / "docs" / "empty.png").write_bytes(b"")
    (tmp_path / "docs" / "guide.md").write_text("# Guide\n\n## Two words\n\n## Two words\n")
    (tmp_path / "README.md").write_text(
        "# Top\n"
        "[fine](docs/guide.md#two-words-1) [here](#top) ![ok](docs/good.png) [web](https://example.com/x.md)\n"
        "[missing file](docs/nowhere.md)\n"
        "[missing anchor](docs/guide.md#three-words)\n"
        "![missing picture](docs/gone.png) <img src=\"docs/empty.png\">\n"
        "```\n[in a fence](docs/fenced.md)\n```\n"
        "and `[inline code](docs/inline.md)`\n")
    broken = doc_links.check(tmp_path)
    got = {(str(b.file), b.line, b.target) for b in broken}
    assert got == {("README.md", 3, "docs/nowhere.md"), ("README.md", 4, "docs/guide.md#three-words"),
                   ("README.md", 5, "docs/gone.png"), ("README.md", 5, "docs/empty.png")}, broken
    assert "README.md:4: docs/guide.md#three-words" in str(next(b for b in broken if b.line == 4))
