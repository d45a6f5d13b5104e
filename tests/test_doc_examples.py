"""Every example of the documentation runs, and prints what the page says it prints.

What is collected (one test per example, in page order; ``-k`` picks any of them)

- **Markdown**: ``README.md``, ``CHANGELOG.md`` and every ``docs/*.md`` page, parsed by sybil:

  - ``python`` blocks are executed, the blocks of one page in order in one namespace (a block
    may use what an earlier block of its page defined; a test that runs one block alone runs
    the page's earlier blocks first). The comment lines ``# ...`` right after a
    ``print(...)`` line are output the block must print, in that order. A block starting
    with ``>>>`` is a doctest.
  - ``sh`` blocks: every line (``\\`` continues it; ``# ...`` comments dropped) is a command.
  - ``text`` blocks whose first line starts with ``$`` are console sessions: each ``$ ...``
    line a command, the lines up to the next ``$`` what it prints (``...`` alone on a line:
    any lines; inside a line: any text). Other ``text`` blocks are shown text (messages,
    synopses), not examples.
  - ``text`` blocks after ``<!-- output of: COMMAND -->``: the output of a full study, which
    the small one cannot reproduce row by row: COMMAND runs, and every line of the block but
    the table rows must be printed in that order.
  - ``toml`` blocks: a whole study (it has ``[analyses]``) must validate and resolve
    (``resolve_study``, what ``load_study`` does with a file); a fragment (a ``[[sweep]]``
    table) must, added to the page's last whole study.
- **Study files**: every command in the comments of ``studies/*.toml`` and
  ``studies/table2/*.toml`` (after ``Run:``, ``;``-separated, or a comment line of its own
  that starts with ``pipeline`` or ``python``).
- **Help**: the examples at the end of ``pipeline run --help``.
- **Docstrings**: the ``>>>`` examples of every ``pipeline`` module (doctest).

How a command runs

- ``pipeline ARGS`` is ``python -m pipeline ARGS`` of this checkout, ``python ARGS`` this
  interpreter, each a subprocess in the sandbox (below); it must exit 0, and with a console
  session print what the page shows.
- ``python3 dev.py COMMAND ...`` is not run (it bootstraps ``.venv``, runs this very suite or
  reaches PyPI): COMMAND must be one of ``dev.py``'s commands; and the ``uv pip compile``
  block of the README must be exactly the command ``python3 dev.py lock`` runs.
- Anything else fails, unless the block is marked (the only way a block is left out):
  ``<!-- shown, not run: REASON -->`` on the line before its fence, e.g. a job script that
  needs a queue system. ``grep -rn "shown, not run" README.md docs`` lists them.

The sandbox: small stores instead of the shipped studies' real ones

A session-scoped directory holds ``studies/`` (and ``studies/table2/``) with every shipped
study under its own name, made small by ``_reduce`` (a few realizations; loci on 31 speeds;
short sweeps where no printed table depends on the grid; rare events with 100 samples per
level; stopping rules checked every 20 realizations with a target they meet). A store
``results/<study>.zarr`` that an example reads is run from that small study first, in this
process. In commands whose output the page does not show, ``--workers N`` becomes
``--workers 0``, and ``pipeline run`` and
``pipeline verify`` without it get ``--workers 0`` (one process: no local cluster to start on
the shared test machine; the cluster paths have tests of their own), and ``pipeline table2``
gets ``--realizations 20``. The study files' commands and the help's run through
``pipeline.cli.main`` in this process (one interpreter start-up for some thirty commands); the
pages' commands run as subprocesses.

Output: a number in an expected line stands for any number (also a 12-digit study hash) when
the example uses a shipped study (its page's numbers are the full study's, measured as the
page says); otherwise numbers must match exactly. Runs of spaces count as one and runs of
dashes as three (column widths follow the numbers).
"""

from __future__ import annotations

import argparse
import contextlib
import doctest
import importlib
import io
import os
import pkgutil
import re
import shlex
import subprocess
import sys
import tomllib
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest
from sybil import Sybil
from sybil.document import Document
from sybil.parsers.markdown import CodeBlockParser

import pipeline
from pipeline.cli import build_parser
from pipeline.study import load_study, resolve_study, run_study

ROOT = Path(__file__).resolve().parents[1]
PAGES = sorted(["README.md", "CHANGELOG.md", *(f"docs/{p.name}"
                                              for p in (ROOT / "docs").glob("*.md"))])
STUDY_FILES = sorted(f"studies/{p.name}" for p in (ROOT / "studies").glob("*.toml")) + sorted(
    f"studies/table2/{p.name}" for p in (ROOT / "studies" / "table2").glob("*.toml"))  # a link
SHIPPED = {Path(p).stem: p for p in STUDY_FILES}
MARK = re.compile(r"<!--\s*shown, not run:\s*(?P<reason>[^>]*?)\s*-->\s*\n\s*$")
#: a block another test runs in its own set-up (docs/cluster.md: servers on free ports)
RUN_BY = re.compile(r"<!--\s*run by (?P<test>tests/\w+\.py):\s*(?P<reason>[^>]*?)\s*-->"
                    r"\s*\n\s*$")
OUTPUT_OF = re.compile(r"<!--\s*output of:\s*(?P<command>[^>]*?)\s*-->\s*\n\s*$")
NUMBER = re.compile(r"(?<![\w.])[-+]?(?:\d+(?:\.\d*)?|\.\d+)(?:[eE][-+]?\d+)?(?![\w.])"
                    r"|\b[0-9a-f]{12}\b|\b(?:nan|inf|NaN)\b")
TABLE2_REALIZATIONS = "20"


# ------------------------------------------------------------------ the small studies
def _reduce(name: str, data: dict[str, Any]) -> dict[str, Any]:
    """The small version of shipped study ``name`` (its TOML ``data``), same keys and names."""
    d = dict(data)
    if "rare_event" in d:
        d["rare_event"] = {**d["rare_event"], "samples_per_level": 100, "below": 8.8,
                           "max_levels": 4}
        if d["rare_event"].get("method") == "active_learning":  # 20, a round, a correction
            d["rare_event"].update({"max_evaluations": 60, "learning_batch": 20,
                                    "initial_samples": 20, "correction_samples": 20})
        d["run"] = {"block_size": 50}
        return d
    if "sensitivity" in d["analyses"]:  # a design of 2 base samples over 4 cars: 12 rows
        d["model"] = {**d["model"], "n_cars": 4}
        d["analyses"] = {**d["analyses"], "sensitivity": {**d["analyses"]["sensitivity"],
                                                          "base_samples": 2}}
        d["realizations"] = 2 * (4 + 2)
        d["run"] = {"block_size": 6}
        return d
    small = {"demo": 40, "ltb_distributed_kf_kb": 40, "ltb_kf_kb_until_converged": 60,
             "chain_weak_disorder": 20, "regime_map_ltb": 10, "regime_map_leb": 10}
    d["realizations"] = min(int(d["realizations"]), small.get(name, 6))
    d["run"] = {"block_size": max(1, min(int(d.get("run", {}).get("block_size", 200)),
                                         d["realizations"] // 2))}
    an = {k: dict(v) for k, v in d["analyses"].items()}
    if "loci" in an:
        an["loci"]["n_u"] = 31
        an["loci"]["realizations"] = min(an["loci"].get("realizations", 3), d["realizations"])
    d["analyses"] = an
    if "stopping" in d:
        n = min(20, d["realizations"])
        d["stopping"] = {**d["stopping"], "check_every": n, "min_realizations": n,
                         "target": 1.0}
    if name == "leb_length_sweep":
        d["sweep"] = [{**d["sweep"][0], "values": [8, 16]}]
    elif name.startswith("chain_"):
        d["model"] = {**d["model"], "n_cars": 30}
        an["modal"]["n_modes"] = 12
        if "stopping" in d:
            d["stopping"]["mode"] = 6
    elif "sweep" in d:
        # regime maps: 3 x 3 cells across the transition, with the paper's train
        cut = {"regime_map_ltb": {"sigma": slice(5, 8), "k_eta": slice(3, 6)},
               "regime_map_leb": {"sigma": slice(7, 10), "k_eta": slice(6, 9)}}.get(name, {})
        d["sweep"] = [{**s, "values": s["values"][cut.get(s["name"], slice(0, 2))]}
                      for s in d["sweep"]]
    return d


@dataclass
class Sandbox:
    """The directory the examples run in, with the small studies; stores made on demand."""

    path: Path
    env: dict[str, str]
    made: set[str] = field(default_factory=set)
    ran: set[str] = field(default_factory=set)  # commands without expected output, run once

    def need_stores(self, text: str, skip: frozenset[str] = frozenset()) -> bool:
        """Run the small study of every shipped store ``text`` names (not those in ``skip``);
        whether ``text`` names a shipped study or store at all."""
        names = set(re.findall(r"results/([\w.-]+)\.zarr", text)) & set(SHIPPED)
        named = bool(names) or any(p in text for p in SHIPPED.values())
        for n in sorted(names - skip - self.made):
            store = self.path / "results" / f"{n}.zarr"
            if not store.exists():
                run_study(load_study(self.path / SHIPPED[n]), store, workers=0,
                          progress=False)
            self.made.add(n)
        return named


@pytest.fixture(scope="session")
def sandbox(tmp_path_factory: pytest.TempPathFactory,
            toml_text: Callable[[dict[str, Any]], str]) -> Sandbox:
    path = tmp_path_factory.mktemp("doc_examples")
    for rel in STUDY_FILES:
        data = tomllib.loads((ROOT / rel).read_text(encoding="utf-8"))
        target = path / rel
        target.parent.mkdir(parents=True, exist_ok=True)
        target.write_text(toml_text(_reduce(Path(rel).stem, data)), encoding="utf-8")
        load_study(target)  # a reduction that breaks a study fails here, not in an example
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), env.get("PYTHONPATH", "")]).rstrip(
        os.pathsep)
    env.update({"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1",
                "MPLBACKEND": "Agg"})
    return Sandbox(path, env)


# ------------------------------------------------------------------ output comparison
def _normalize(line: str, numbers: bool) -> str:
    line = re.sub(r"-{3,}", "---", line.strip())
    if not numbers:
        line = NUMBER.sub("#", line)
    return re.sub(r"\s+", " ", line)


def _line_fits(want: str, got: str) -> bool:
    """One normalized line: equal, or with ``...`` inside it standing for any text."""
    if "..." not in want:
        return want == got
    return re.fullmatch(".*".join(re.escape(p) for p in want.split("...")), got) is not None


def _match(expected: list[str], printed: list[str], exact_numbers: bool, what: str) -> None:
    """``expected`` (with ``...`` lines: any lines) must be ``printed``, line by line."""
    want = [_normalize(x, exact_numbers) for x in expected]
    got = [_normalize(x, exact_numbers) for x in printed]

    def fits(i: int, j: int) -> bool:
        if i == len(want):
            return j == len(got)
        if want[i] == "...":
            return any(fits(i + 1, k) for k in range(j, len(got) + 1))
        return j < len(got) and _line_fits(want[i], got[j]) and fits(i + 1, j + 1)

    if not fits(0, 0):
        pytest.fail(f"{what}: the page shows\n  " + "\n  ".join(expected)
                    + "\nbut it printed\n  " + "\n  ".join(printed), pytrace=False)


# ------------------------------------------------------------------ commands
def _dev_commands() -> set[str]:
    text = (ROOT / "dev.py").read_text(encoding="utf-8")
    body = re.search(r"COMMANDS[^=]*=\s*\{(.*?)\}", text, re.S)
    assert body, "dev.py has no COMMANDS table"
    return set(re.findall(r'"([\w-]+)":', body.group(1)))


def _lock_commands() -> list[list[str]]:
    """The two ``uv pip compile`` commands of ``python3 dev.py lock`` (dev lock, runtime)."""
    spec = importlib.util.spec_from_file_location("_dev", ROOT / "dev.py")
    assert spec and spec.loader
    dev = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(dev)
    return [["uv", *dev.DEV_LOCK_ARGS], ["uv", *dev.LOCK_ARGS]]


def _argv(command: str, keep_workers: bool = False) -> list[str]:
    """The subprocess argv of a documented command (with the sandbox's substitutions; the
    worker count kept where the page shows the output, which names it)."""
    words = shlex.split(command)
    if words[0] == "pipeline":
        args = words[1:]
        if args and args[0] == "table2" and "--realizations" not in args:
            args += ["--realizations", TABLE2_REALIZATIONS]
        if args[:1] == ["validate"] and len(args) > 1 and (ROOT / args[1]).is_file():
            args[1] = str(ROOT / args[1])  # validating runs nothing: the shipped file itself
        if keep_workers:
            pass
        elif "--workers" in args:
            args[args.index("--workers") + 1] = "0"
        elif args and args[0] in ("run", "verify") and "--scheduler" not in args:
            args += ["--workers", "0"]
        if args and args[0] in ("run", "table2", "verify"):
            args += ["--no-progress"] if args[0] == "run" and "--no-progress" not in args \
                else []
        return [sys.executable, "-m", "pipeline", *args]
    if words[0] == "python":
        return [sys.executable, *words[1:]]
    raise AssertionError(f"{command!r}: not a pipeline or python command (mark the block "
                         "'<!-- shown, not run: REASON -->' if it cannot run here)")


def _in_process(box: Sandbox, argv: list[str]) -> subprocess.CompletedProcess[str]:
    """``pipeline.cli.main`` of a ``pipeline`` command in this process (the study files'
    and the help's commands: one interpreter start-up for all of them)."""
    assert argv[1:3] == ["-m", "pipeline"], argv
    from pipeline.cli import main

    here, out, err = os.getcwd(), io.StringIO(), io.StringIO()
    os.chdir(box.path)
    try:
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            code = main(argv[3:])
    finally:
        os.chdir(here)
    return subprocess.CompletedProcess(argv, code, out.getvalue(), err.getvalue())


def _run_command(box: Sandbox, command: str, expected: list[str] | None, what: str,
                 in_process: bool = False) -> None:
    words = shlex.split(command)
    if words[:2] == ["python3", "dev.py"]:
        assert len(words) > 2 and words[2] in _dev_commands(), (
            f"{what}: {command!r}: dev.py has no command {words[2:3]}")
        return
    if words[:3] == ["uv", "pip", "compile"]:
        assert words in _lock_commands(), (f"{what}: the page's uv command is not one that "
                                           f"'python3 dev.py lock' runs: {_lock_commands()}")
        return
    if expected is None and command in box.ran:
        return  # the same command again (e.g. `pipeline table2` in ten study files)
    skip: frozenset[str] = frozenset()
    if words[:2] == ["pipeline", "run"]:  # the command makes its own store
        target = words[words.index("--store") + 1] if "--store" in words else \
            f"results/{Path(words[2]).stem}.zarr"
        skip = frozenset({Path(target).stem})
        if expected is not None:  # the page shows a whole run: start from no store
            import shutil

            shutil.rmtree(box.path / target, ignore_errors=True)
            box.made.discard(Path(target).stem)
    argv = _argv(command, keep_workers=expected is not None)
    # a shipped study's store, or sizes the sandbox changed: the page's numbers are not these
    shipped = box.need_stores(command, skip) or argv[3:] != words[1:]
    for p in re.findall(r"--(?:png|out)\s+(\S+)", command):
        (box.path / p).parent.mkdir(parents=True, exist_ok=True)
    if in_process and words[0] == "pipeline":
        proc = _in_process(box, argv)
    else:
        proc = subprocess.run(argv, cwd=box.path, env=box.env, capture_output=True,
                              text=True, timeout=600)
    assert proc.returncode == 0, (f"{what}: {command!r} exited {proc.returncode}:\n"
                                  f"{proc.stdout[-2000:]}\n{proc.stderr[-3000:]}")
    box.ran.add(command)
    if expected is not None:
        _match(expected, proc.stdout.rstrip("\n").splitlines(), not shipped,
               f"{what}: {command}")


def _commands(source: str) -> list[str]:
    out, pending = [], ""
    for raw in source.splitlines():
        line = raw.split(" #")[0].rstrip() if not raw.lstrip().startswith("#") else ""
        if line.endswith("\\"):
            pending += line[:-1] + " "
            continue
        line = (pending + line).strip()
        pending = ""
        if line:
            out.append(line)
    return out


def _session(source: str) -> Iterator[tuple[str, list[str]]]:
    command, output = None, []
    for line in source.rstrip("\n").splitlines():
        if line.startswith("$ "):
            if command is not None:
                yield command, output
            command, output = line[2:].strip(), []
        else:
            output.append(line)
    if command is not None:
        yield command, output


# ------------------------------------------------------------------ the examples
@dataclass
class DocExample:
    """One collected example: where it is, what kind, its source and how to run it."""

    id: str
    kind: str
    source: str
    page: str = ""
    index: int = 0
    shown_reason: str | None = None
    extra: dict[str, Any] = field(default_factory=dict)


def _markdown_examples(pages: list[str] = PAGES, root: Path = ROOT) -> list[DocExample]:
    parser = CodeBlockParser(language=r"\w+")
    sybil = Sybil(parsers=[_AnyBlock(parser)], patterns=pages, path=str(root))
    out: list[DocExample] = []
    for page in pages:
        doc = sybil.parse(root / page)
        last_study: str | None = None
        for i, ex in enumerate(doc.examples()):
            lang, src = ex.region.lexemes["arguments"], str(ex.region.parsed)
            before = doc.text[:ex.region.start]
            mark = MARK.search(before[-300:])
            by = RUN_BY.search(before[-300:])
            if by is not None:
                assert (root / by.group("test")).is_file(), by.group(0)
                mark = by  # run there, with its own fixtures: skipped here, saying where
            line = doc.text[:ex.region.start].count("\n") + 1
            base = DocExample(f"{page}:{line}", lang, src, page, i,
                              (f"run by {by.group('test')} ({by.group('reason')})" if by
                               else mark.group("reason")) if mark else None)
            if lang == "python":
                out.append(base)
            elif lang == "sh":
                out.append(base)
            elif lang == "text" and src.startswith("$"):
                base.kind = "console"
                out.append(base)
            elif lang == "text" and (full := OUTPUT_OF.search(before[-300:])):
                base.kind = "full output"
                base.extra["command"] = full.group("command")
                out.append(base)
            elif lang == "toml":
                if "[analyses" in src or "[rare_event]" in src:
                    last_study = src
                else:  # a fragment: into the page's last study, else a shipped one
                    base.extra["base"] = last_study or (root / "studies" / "demo.toml"
                                                        ).read_text(encoding="utf-8")
                out.append(base)
    return out


class _AnyBlock:
    """Sybil parser yielding every fenced block (the test, not sybil, evaluates them)."""

    def __init__(self, parser: CodeBlockParser) -> None:
        self.lexers = parser.lexers

    def __call__(self, document: Document) -> Iterator[Any]:
        for region in self.lexers(document):
            region.parsed = region.lexemes["source"]
            region.evaluator = lambda example: None
            yield region


def _study_file_examples() -> list[DocExample]:
    out = []
    for rel in STUDY_FILES:
        comments = [ln[1:].strip() for ln in (ROOT / rel).read_text().splitlines()
                    if ln.startswith("#")]
        found = []
        for text in comments:  # a command is on one comment line
            found += re.findall(r"`((?:pipeline|python) [^`]+)`", text)
            for m in re.finditer(r"Run:\s*([^`(]*?)(?:\(|$|\.\s)", text):
                found += [c.strip(" `") for c in m.group(1).split(";")]
            if re.match(r"(pipeline|python) ", text):
                found.append(text)
        found = [c for c in dict.fromkeys(found) if re.match(r"(pipeline|python) ", c)]
        for k, c in enumerate(found):
            out.append(DocExample(f"{rel}#{k}", "command", c, rel, k))
    return out


def _help_examples() -> list[DocExample]:
    parser = build_parser()
    run = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction)
               ).choices["run"]
    lines = (run.epilog or "").splitlines()
    cmds = [ln.split("#")[0].strip() for ln in lines if ln.strip().startswith("pipeline ")]
    return [DocExample(f"pipeline run --help#{k}", "command", c) for k, c in enumerate(cmds)]


def _docstring_examples() -> list[DocExample]:
    out = []
    finder = doctest.DocTestFinder()
    for info in pkgutil.walk_packages(pipeline.__path__, "pipeline."):
        if info.name.endswith("__main__"):
            continue
        module = importlib.import_module(info.name)
        for test in finder.find(module):
            if test.examples and test.name.startswith(info.name):
                out.append(DocExample(f"docstring {test.name}", "doctest", test.name,
                                      extra={"module": info.name}))
    return out


EXAMPLES = (_markdown_examples() + _study_file_examples() + _help_examples()
            + _docstring_examples())


# ------------------------------------------------------------------ running them
class _Page:
    """One page's namespace and which of its python blocks have run (in order)."""

    def __init__(self) -> None:
        self.namespace: dict[str, Any] = {"__name__": "__doc_example__"}
        self.done: dict[int, BaseException | None] = {}
        self.shipped = False


_PAGES: dict[str, _Page] = {}


def _exec_python(box: Sandbox, ex: DocExample) -> None:
    page = _PAGES.setdefault(ex.page, _Page())
    for prior in EXAMPLES:  # the page's earlier python blocks first, once
        if prior.page == ex.page and prior.kind == "python" and prior.index < ex.index \
                and prior.index not in page.done:
            try:
                _exec_block(box, page, prior)
                page.done[prior.index] = None
            except BaseException as exc:  # noqa: BLE001 - re-raised for the block that needs it
                page.done[prior.index] = exc
    failed = [p for p, e in page.done.items() if e is not None and p < ex.index]
    if failed:
        pytest.fail(f"{ex.id}: an earlier block of {ex.page} failed ({page.done[failed[0]]!r})",
                    pytrace=False)
    try:
        _exec_block(box, page, ex)
        page.done[ex.index] = None
    except BaseException as exc:
        page.done[ex.index] = exc
        raise


def _exec_block(box: Sandbox, page: _Page, ex: DocExample) -> None:
    page.shipped = box.need_stores(ex.source) or page.shipped
    here = os.getcwd()
    os.chdir(box.path)
    buf = io.StringIO()
    try:
        if ex.source.startswith(">>>"):
            test = doctest.DocTestParser().get_doctest(ex.source, page.namespace, ex.id,
                                                       ex.page, 0)
            runner = doctest.DocTestRunner(optionflags=doctest.ELLIPSIS)
            with contextlib.redirect_stdout(buf):
                runner.run(test, clear_globs=False)
            assert runner.failures == 0, buf.getvalue()
            return
        with contextlib.redirect_stdout(buf):
            exec(compile(ex.source, ex.id, "exec"), page.namespace)
    finally:
        os.chdir(here)
    _match_in_order(_expected(ex.source), buf.getvalue().splitlines(), not page.shipped,
                    ex.id)


def _expected(code: str) -> list[str]:
    """The comment lines right after each ``print(`` line: the output, in order."""
    out, after_print = [], False
    for line in code.splitlines():
        if line.startswith("print("):
            after_print = True
            continue
        if after_print and line.startswith("# "):
            out.append(line[2:])
            continue
        after_print = False
    return out


def _match_in_order(expected: list[str], printed: list[str], exact_numbers: bool,
                    what: str) -> None:
    """Every expected line is printed, in that order (a block may print lines the page
    describes in prose instead of a comment)."""
    got = iter(_normalize(x, exact_numbers) for x in printed)
    for want in expected:
        if not any(_line_fits(_normalize(want, exact_numbers), line) for line in got):
            pytest.fail(f"{what}: the page shows {want!r} (in this order), but it printed\n  "
                        + "\n  ".join(printed), pytrace=False)


def _run_full_output(box: Sandbox, ex: DocExample) -> None:
    """A full study's printed output (``<!-- output of: COMMAND -->`` before the block): the
    command runs on the small store, and every line the page shows that is not a table row
    (a row starts with a number: the small grid has other rows) is printed, in order, a run
    of numbers standing for any run of numbers."""
    command = ex.extra["command"]
    box.need_stores(command)
    proc = subprocess.run(_argv(command), cwd=box.path, env=box.env, capture_output=True,
                          text=True, timeout=600)
    assert proc.returncode == 0, f"{ex.id}: {command!r} exited {proc.returncode}:\n{proc.stderr}"

    def skeleton(line: str) -> str:
        return re.sub(r"#(?: #)+", "#", _normalize(line, numbers=False))

    want = [x for x in ex.source.splitlines() if x.strip() and not skeleton(x).startswith("#")]
    printed = [skeleton(x) for x in proc.stdout.splitlines()]
    got = iter(printed)
    for line in want:
        if not any(skeleton(line) == p for p in got):
            pytest.fail(f"{ex.id}: {command}: the page shows {line!r} (in this order), but the "
                        "command printed\n  " + "\n  ".join(proc.stdout.splitlines()),
                        pytrace=False)


def _run_toml(box: Sandbox, ex: DocExample) -> None:
    text = ex.source
    if ex.extra.get("base"):
        base = tomllib.loads(ex.extra["base"])
        base.update(tomllib.loads(text))
        data = base
    else:
        data = tomllib.loads(text)
    resolve_study(data)


@pytest.mark.parametrize("ex", EXAMPLES, ids=[e.id for e in EXAMPLES])
def test_documented_example_runs(ex: DocExample, sandbox: Sandbox) -> None:
    if ex.shown_reason is not None:
        assert ex.shown_reason.strip(), f"{ex.id}: 'shown, not run' needs a reason"
        pytest.skip(f"shown, not run: {ex.shown_reason}")
    if ex.kind == "python":
        _exec_python(sandbox, ex)
    elif ex.kind == "sh":
        for command in _commands(ex.source):
            _run_command(sandbox, command, None, ex.id)
    elif ex.kind == "command":
        _run_command(sandbox, ex.source, None, ex.id, in_process=True)
    elif ex.kind == "console":
        for command, output in _session(ex.source):
            _run_command(sandbox, command, output, ex.id)
    elif ex.kind == "full output":
        _run_full_output(sandbox, ex)
    elif ex.kind == "toml":
        _run_toml(sandbox, ex)
    elif ex.kind == "doctest":
        _run_doctest(sandbox, ex)
    else:  # pragma: no cover - the collector only makes the kinds above
        raise AssertionError(ex.kind)


def _run_doctest(box: Sandbox, ex: DocExample) -> None:
    module = importlib.import_module(ex.extra["module"])
    tests = [t for t in doctest.DocTestFinder().find(module) if t.name == ex.source]
    box.need_stores("\n".join(e.source for t in tests for e in t.examples))
    here = os.getcwd()
    os.chdir(box.path)
    try:
        runner = doctest.DocTestRunner(optionflags=doctest.ELLIPSIS)
        buf = io.StringIO()
        for t in tests:
            runner.run(t, out=buf.write)
    finally:
        os.chdir(here)
    assert runner.failures == 0, buf.getvalue()


def test_the_collector_finds_every_kind() -> None:
    """The counts below are what the pages hold; a block the collector stops seeing (a
    changed fence, a new language) shows here."""
    kinds: dict[str, int] = {}
    for e in EXAMPLES:
        kinds[e.kind] = kinds.get(e.kind, 0) + 1
    assert {"python", "sh", "console", "toml", "command", "doctest"} <= set(kinds), kinds
    assert len([f for f in STUDY_FILES if f.startswith("studies/table2/")]) == 10
    without = set(STUDY_FILES) - {e.page for e in EXAMPLES if e.kind == "command"}
    assert not without, f"study files whose comments give no command to run them: {without}"
    shown = [e.id for e in EXAMPLES if e.shown_reason is not None]
    print(f"{len(EXAMPLES)} examples: {kinds}; shown, not run: {shown or 'none'}")


def test_shown_not_run_is_an_explicit_marker(tmp_path: Path) -> None:
    """Only the marker on the line before a fence leaves a block out, and it carries its
    reason; an unmarked block of an unknown command fails."""
    (tmp_path / "p.md").write_text(
        "# page\n\n<!-- shown, not run: needs a SLURM queue -->\n```sh\nsbatch job.sh\n```\n\n"
        "```sh\nsbatch other.sh\n```\n", encoding="utf-8")
    marked, plain = _markdown_examples(["p.md"], tmp_path)
    assert marked.shown_reason == "needs a SLURM queue" and plain.shown_reason is None
    with pytest.raises(AssertionError, match="not a pipeline or python command"):
        _argv("sbatch other.sh")
