#!/usr/bin/env python3
"""Developer entry point: bootstrap the environment, run the demo, run the checks.

Stdlib only; runs with any Python >= 3.11.

    python3 dev.py demo [ARGS...]   bootstrap .venv with the runtime only (environment.lock),
                                    then `pipeline run studies/demo.toml --store
                                    results/demo.zarr ARGS...` and `pipeline report`
    python3 dev.py test [ARGS...]   bootstrap .venv with the runtime and the test, docs and
                                    browser tooling (environment-dev.lock), then ruff check,
                                    mypy and pytest ARGS... (e.g. -m "not slow"); pytest
                                    runs one process per core (pytest-xdist `-n auto`)
                                    unless ARGS say otherwise (`-n 0`: one process)
    python3 dev.py docs             bootstrap as for test, then build the documentation
                                    (docs/*.md, the executed tutorial and the API reference)
                                    with Sphinx into docs/_build/html, warnings as errors
    python3 dev.py install-browser  install Debian's chromium and fonts-liberation (root only;
                                    the one browser test skips without them)
    python3 dev.py lock [ARGS...]   regenerate environment-dev.lock and environment.lock from
                                    pyproject.toml (ARGS go to `uv pip compile`, e.g. --upgrade)
    python3 dev.py bootstrap [runtime|dev]
                                    only (re)build .venv (default: dev)

The virtual environment is built with `pip install --require-hashes -r LOCK` followed by
`pip install --no-deps -e .`. The two locks pin the same versions; environment-dev.lock only adds
packages, so a runtime .venv is topped up in place when the tests first run. .venv is rebuilt
from scratch whenever a lock it was built from (or the interpreter) changes; a change to
pyproject.toml alone only re-runs the editable install.
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator, Sequence
from pathlib import Path

ROOT = Path(__file__).resolve().parent
VENV = ROOT / ".venv"
LOCK = ROOT / "environment.lock"
DEV_LOCK = ROOT / "environment-dev.lock"
PYPROJECT = ROOT / "pyproject.toml"
LOCK_STAMP = VENV / ".environment.lock.sha256"
EDITABLE_STAMP = VENV / ".pyproject.toml.sha256"

# The lock targets CPython 3.11 on linux x86_64 (manylinux_2_28 wheels).
LOCK_PYTHON = (3, 11)
LOCK_PLATFORM = "x86_64-manylinux_2_28"
# uv is only used to compile the locks; it runs from a throwaway venv.
UV_REQUIREMENT = "uv==0.13.14"
# Two locks, one set of pins: environment-dev.lock (the runtime plus the test, docs and browser
# extras) is compiled first, then environment.lock (the runtime alone) constrained to it, so a
# package has the same version in both and the dev lock only adds packages.
DEV_EXTRAS = ("test", "docs", "browser")
_COMMON_ARGS = [
    "--generate-hashes",
    "--python-version",
    f"{LOCK_PYTHON[0]}.{LOCK_PYTHON[1]}",
    "--python-platform",
    LOCK_PLATFORM,
    "--custom-compile-command",
    "python3 dev.py lock",
]
DEV_LOCK_ARGS = ["pip", "compile", "pyproject.toml",
                 *(a for e in DEV_EXTRAS for a in ("--extra", e)),
                 *_COMMON_ARGS, "-o", DEV_LOCK.name]
LOCK_ARGS = ["pip", "compile", "pyproject.toml", "-c", DEV_LOCK.name,
             *_COMMON_ARGS, "-o", LOCK.name]
# what each dev.py command needs in .venv: the runtime (demo) or everything (test, docs)
RUNTIME, DEV = "runtime", "dev"

CHROMIUM = Path("/usr/bin/chromium")
# fonts-liberation: metric-compatible Arial/Times/Courier, so pages render alike on every machine.
APT_PACKAGES = ["chromium", "fonts-liberation"]
LINT_PATHS = ["pipeline", "tests", "benchmarks", "dev.py"]


class StepFailed(Exception):
    def __init__(self, what: str, code: int) -> None:
        super().__init__(f"{what} failed (exit code {code})")
        self.code = code


def header(title: str) -> None:
    line = "=" * 72
    print(f"\n{line}\n== {title}\n{line}", flush=True)


def run(
    cmd: Sequence[str | os.PathLike[str]],
    what: str | None = None,
    env: dict[str, str] | None = None,
    stdin: int | None = None,
    stdout: int | None = None,
) -> None:
    args = [os.fspath(c) for c in cmd]
    print("$ " + " ".join(args), flush=True)
    code = subprocess.call(args, cwd=ROOT, env=env, stdin=stdin, stdout=stdout)
    if code != 0:
        raise StepFailed(what or args[0], code)


# The machine's pip config may add local find-links/indexes; pip warns once per package that
# one of them does not carry. Those warnings are noise here and are dropped from the output.
_PIP_NOISE = re.compile(
    r"^WARNING: Location '[^']*' is ignored: it is neither a file nor a directory"
)


def pip(args: Sequence[str | os.PathLike[str]], what: str, python: Path | None = None) -> None:
    python = python or venv_bin("python")
    cmd = [os.fspath(python), "-m", "pip", *(os.fspath(a) for a in args)]
    print("$ " + " ".join(cmd), flush=True)
    proc = subprocess.Popen(cmd, cwd=ROOT, stderr=subprocess.PIPE, text=True, bufsize=1)
    assert proc.stderr is not None
    dropped = 0
    for line in proc.stderr:
        if _PIP_NOISE.match(line):
            dropped += 1
        else:
            sys.stderr.write(line)
            sys.stderr.flush()
    code = proc.wait()
    if dropped:
        print(f"({dropped} pip warnings about local package locations not shown)", flush=True)
    if code != 0:
        raise StepFailed(what, code)


def sha256_of(*parts: bytes) -> str:
    h = hashlib.sha256()
    for p in parts:
        h.update(hashlib.sha256(p).digest())
    return h.hexdigest()


@contextlib.contextmanager
def bootstrap_lock() -> Iterator[None]:
    """Serialise concurrent bootstraps of the same checkout (lock file outside the tree)."""
    key = hashlib.sha256(str(ROOT).encode()).hexdigest()[:16]
    path = Path(tempfile.gettempdir()) / f"pipeline-dev-{key}.lock"
    with open(path, "w") as fh:
        fcntl.flock(fh, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)


def find_lock_python() -> str:
    """An interpreter matching the lock's Python version (3.11)."""
    if sys.version_info[:2] == LOCK_PYTHON:
        return sys.executable
    name = f"python{LOCK_PYTHON[0]}.{LOCK_PYTHON[1]}"
    found = shutil.which(name)
    if found is None:
        sys.exit(
            f"dev.py: environment.lock is for Python {LOCK_PYTHON[0]}.{LOCK_PYTHON[1]}, "
            f"but this is {sys.version.split()[0]} and no {name} is on PATH."
        )
    return found


def venv_bin(name: str) -> Path:
    return VENV / "bin" / name


def venv_env() -> dict[str, str]:
    env = dict(os.environ)
    env["VIRTUAL_ENV"] = str(VENV)
    env["PATH"] = f"{VENV / 'bin'}{os.pathsep}{env.get('PATH', '')}"
    env.pop("PYTHONHOME", None)
    return env


def _stamp(kind: str, interp: bytes) -> str:
    locks = [LOCK.read_bytes()] + ([DEV_LOCK.read_bytes()] if kind == DEV else [])
    return f"{kind}:{sha256_of(*locks, interp)}"


def bootstrap(kind: str = DEV) -> None:
    """Create or refresh .venv so that it matches the lock(s) of ``kind`` and pyproject.toml.

    ``runtime`` (the demo) installs environment.lock only; ``dev`` (tests, docs) installs
    environment-dev.lock, the same pins plus the test, docs and browser tooling. A runtime
    .venv is topped up to dev in place; a dev .venv also serves the runtime.
    """
    for lock in (LOCK, DEV_LOCK) if kind == DEV else (LOCK,):
        if not lock.exists():
            sys.exit(f"dev.py: {lock.name} is missing; run `python3 dev.py lock` first.")
    with bootstrap_lock():
        python = find_lock_python()
        interp = subprocess.run(
            [python, "-c", "import sys; print(sys.version)"],
            check=True,
            capture_output=True,
        ).stdout
        project_hash = sha256_of(PYPROJECT.read_bytes())
        have = LOCK_STAMP.read_text().strip() if LOCK_STAMP.exists() else ""
        if not venv_bin("python").exists():
            have = ""
        runtime_stamp = _stamp(RUNTIME, interp)
        dev_stamp = _stamp(DEV, interp) if DEV_LOCK.exists() else None
        fresh = have == dev_stamp or (kind == RUNTIME and have == runtime_stamp)
        if not fresh:
            t0 = time.monotonic()
            top_up = kind == DEV and have == runtime_stamp
            if not top_up:
                header(f"bootstrap: creating .venv from {LOCK.name}")
                if VENV.is_symlink():
                    VENV.unlink()
                elif VENV.exists():
                    print(f"removing stale {VENV}", flush=True)
                    shutil.rmtree(VENV)
                run([python, "-m", "venv", VENV], "python -m venv")
            lock = DEV_LOCK if kind == DEV else LOCK
            if top_up:
                header(f"bootstrap: adding the test, docs and browser tooling ({lock.name})")
            # The runtime is installed without byte-compiling it: Python compiles what a run
            # imports on first use, and the other ~150 MB of .pyc (the libraries' test suites,
            # modules the pipeline never imports) would only weigh on the demo's .venv.
            no_compile = ["--no-compile"] if kind == RUNTIME else []
            pip(
                ["install", "--no-input", *no_compile, "--require-hashes", "-r", lock],
                f"pip install {' '.join(no_compile + [''])}--require-hashes -r {lock.name}",
            )
            LOCK_STAMP.write_text((dev_stamp if kind == DEV else runtime_stamp) + "\n")
            print(f"locked dependencies installed in {time.monotonic() - t0:.1f} s", flush=True)

        editable_fresh = (
            fresh and EDITABLE_STAMP.exists() and EDITABLE_STAMP.read_text().strip() == project_hash
        )
        if not editable_fresh:
            header("bootstrap: pip install --no-deps -e .")
            pip(["install", "--no-input", "--no-deps", "-e", "."], "pip install --no-deps -e .")
            EDITABLE_STAMP.write_text(project_hash + "\n")


def dpkg_installed(package: str) -> bool:
    try:
        proc = subprocess.run(
            ["dpkg-query", "-W", "-f=${Status}", package],
            capture_output=True,
            text=True,
            check=False,
        )
    except FileNotFoundError:  # not a Debian system
        return False
    return proc.returncode == 0 and proc.stdout.strip() == "install ok installed"


def ensure_chromium() -> None:
    """Debian's chromium (+ fonts) for the browser test; Playwright can't download its own."""
    header("chromium (for the browser test of the report)")
    missing = [p for p in APT_PACKAGES if not dpkg_installed(p)]
    if not missing and CHROMIUM.exists():
        print(f"{CHROMIUM} and {' '.join(APT_PACKAGES)} present", flush=True)
        return
    missing = missing or ["chromium"]
    if os.geteuid() != 0:
        raise StepFailed(
            f"Debian packages {' '.join(missing)} are missing and we are not root; "
            f"install them with: sudo apt-get install {' '.join(missing)}",
            1,
        )
    env = dict(os.environ, DEBIAN_FRONTEND="noninteractive")
    run(["apt-get", "update"], "apt-get update", env=env, stdin=subprocess.DEVNULL)
    # Recommends would add udev, upower, system-config-printer, ...: not needed headless.
    run(
        ["apt-get", "install", "-y", "--no-install-recommends", *missing],
        "apt-get install " + " ".join(missing),
        env=env,
        stdin=subprocess.DEVNULL,
    )
    if not CHROMIUM.exists():
        raise StepFailed(f"apt-get installed chromium but {CHROMIUM} is still missing", 1)


def cmd_test(args: list[str]) -> None:
    bootstrap()
    if not CHROMIUM.exists():
        print(f"note: {CHROMIUM} not found, so the browser test of the report is skipped "
              "(its reason is in pytest's summary); `python3 dev.py install-browser` installs "
              "it (as root)", flush=True)
    env = venv_env()
    if not any(a in ("-n", "--numprocesses", "-p") or a.startswith(("-n", "--numprocesses="))
               for a in args):
        # pytest-xdist: one test process per core (the tests keep their own stores, ports and
        # folders, so they run side by side); `-n 0` runs them in this process
        args = ["-n", "auto", *args]
    if not any(a.startswith("--durations") for a in args):
        args = ["--durations=20", *args]  # the slowest tests, for keeping the suite short
    # Paths not yet in the tree (git keeps no empty folders) are left out, not errors.
    lint_paths = [p for p in LINT_PATHS if (ROOT / p).exists()]
    steps: list[tuple[str, list[str | os.PathLike[str]]]] = [
        ("ruff check " + " ".join(lint_paths), [venv_bin("ruff"), "check", *lint_paths]),
        ("mypy (configured in pyproject.toml)", [venv_bin("mypy")]),
        ("pytest " + " ".join(args), [venv_bin("pytest"), *args]),
    ]
    # Every check runs even if an earlier one failed, so one run shows all problems.
    failures: list[StepFailed] = []
    for title, cmd in steps:
        header(title)
        try:
            run(cmd, title.split(" (")[0].strip(), env=env)
        except StepFailed as exc:
            failures.append(exc)
    if failures:
        print("\nfailed: " + "; ".join(str(f) for f in failures), flush=True)
        # pytest's own exit code wins when it failed (5 = no tests collected is a failure too).
        raise failures[-1]


def cmd_demo(args: list[str]) -> None:
    bootstrap(RUNTIME)
    env = venv_env()
    header("pipeline run studies/demo.toml")
    run(
        [venv_bin("pipeline"), "run", "studies/demo.toml", "--store", "results/demo.zarr", *args],
        "pipeline run",
        env=env,
    )
    header("pipeline report results/demo.zarr")
    run(
        [venv_bin("pipeline"), "report", "results/demo.zarr", "--out", "reports/demo"],
        "pipeline report",
        env=env,
    )


DOCS_OUT = ROOT / "docs" / "_build" / "html"


def cmd_docs(args: list[str]) -> None:
    bootstrap()
    header("sphinx-build -W docs docs/_build/html")
    # -E: read every page again, so every warning shows (and fails) on every build
    run([venv_bin("python"), "-m", "sphinx", "-E", "-W", "--keep-going", "-q", "-b", "html",
         "docs", DOCS_OUT, *args], "sphinx-build", env=venv_env())
    print(f"open {DOCS_OUT / 'index.html'}", flush=True)


def cmd_lock(args: list[str]) -> None:
    # uv keeps the pins already in the locks where pyproject still allows them; extra
    # arguments go to both `uv pip compile` runs, e.g. --upgrade or --upgrade-package NAME.
    with tempfile.TemporaryDirectory(prefix="pipeline-uv-") as tmp:
        tool = Path(tmp) / "venv"
        run([sys.executable, "-m", "venv", tool], "python -m venv (uv)")
        pip(
            ["install", "--no-input", "-q", UV_REQUIREMENT],
            f"pip install {UV_REQUIREMENT}",
            python=tool / "bin" / "python",
        )
        for compile_args in (DEV_LOCK_ARGS, LOCK_ARGS):
            header(f"lock: uv {' '.join([*compile_args, *args])}")
            # uv also echoes the lock on stdout; the file is what matters.
            run(
                [tool / "bin" / "uv", *compile_args, *args],
                "uv pip compile",
                stdout=subprocess.DEVNULL,
            )
            print(f"wrote {compile_args[-1]}", flush=True)


def cmd_install_browser(args: list[str]) -> None:
    if args:
        sys.exit("dev.py install-browser takes no arguments")
    ensure_chromium()


def cmd_bootstrap(args: list[str]) -> None:
    if args not in ([], [RUNTIME], [DEV]):
        sys.exit(f"dev.py bootstrap takes one optional argument, {RUNTIME} or {DEV} (default)")
    bootstrap(args[0] if args else DEV)


COMMANDS = {
    "demo": cmd_demo,
    "test": cmd_test,
    "docs": cmd_docs,
    "lock": cmd_lock,
    "bootstrap": cmd_bootstrap,
    "install-browser": cmd_install_browser,
}


def main(argv: list[str]) -> int:
    if not argv or argv[0] not in COMMANDS:
        print(__doc__, file=sys.stderr)
        return 2
    command, rest = argv[0], argv[1:]
    if rest[:1] == ["--"]:
        rest = rest[1:]
    t0 = time.monotonic()
    try:
        COMMANDS[command](rest)
    except StepFailed as exc:
        print(f"\ndev.py {command}: {exc}", file=sys.stderr, flush=True)
        return exc.code
    except KeyboardInterrupt:
        return 130
    print(f"\ndev.py {command}: OK ({time.monotonic() - t0:.1f} s)", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
