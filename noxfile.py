"""nox sessions: `nox -s tests`, `nox -s lint`. Each installs the project with the CPU torch pin."""

import nox

nox.options.sessions = ["lint", "tests"]
INSTALL = ("-c", "constraints-cpu.txt", "-e", ".[dev]")


@nox.session
def tests(session: nox.Session) -> None:
    session.install(*INSTALL)
    session.run("python", "-m", "pytest", *session.posargs)


@nox.session
def lint(session: nox.Session) -> None:
    session.install("ruff")
    session.run("ruff", "check", "cprl", "analysis", "tests", "benchmarks", "examples",
                "noxfile.py")
