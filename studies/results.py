"""docs/results.md, written by the tools that measure.

Each tool owns a marked section of the file::

    <!-- results:NAME -->
    ... what the tool emitted, with the command that made it ...
    <!-- /results:NAME -->

and :func:`write_section` replaces that section in place (or appends it),
so rerunning a tool updates its own figures and leaves the others alone.
"""
from __future__ import annotations

import datetime
import platform
import re
import sys
from pathlib import Path


def _markers(name: str) -> tuple[str, str]:
    if not re.fullmatch(r"[a-z0-9_-]+", name):
        raise ValueError(f"section name {name!r}: lower-case letters, digits, '-' and '_' only")
    return f"<!-- results:{name} -->", f"<!-- /results:{name} -->"


def provenance(command: str) -> str:
    """A line saying how and where the figures were made."""
    today = datetime.date.today().isoformat()
    return (f"*{today}, `{command}`, Python {platform.python_version()} on {platform.machine()}, "
            f"{_cores()} cores.*")


def _cores() -> int:
    import os

    return os.cpu_count() or 1


def _command() -> str:
    """The command line of this process, as a user would type it (no paths of this machine)."""
    program = Path(sys.argv[0])
    if program.suffix == ".py":
        head = f"python -m {program.parent.name}.{program.stem}"
    else:
        head = program.name
    return " ".join([head, *(Path(a).name if "/" in a else a for a in sys.argv[1:])])


def write_section(path: Path, name: str, title: str, markdown: str, command: str | None = None) -> None:
    """Put ``markdown`` under ``title`` in the section ``name`` of ``path``."""
    begin, end = _markers(name)
    command = command if command is not None else _command()
    body = f"{begin}\n## {title}\n\n{provenance(command)}\n\n{markdown.strip()}\n{end}\n"
    path = Path(path)
    text = path.read_text() if path.exists() else "# Results\n\nWritten by the tools; rerun one to update its section.\n\n"
    pattern = re.compile(re.escape(begin) + r".*?" + re.escape(end) + r"\n?", re.S)
    if pattern.search(text):
        text = pattern.sub(lambda _: body, text, count=1)
    else:
        text = text.rstrip("\n") + "\n\n" + body
    path.write_text(text)


class _Tee:
    def __init__(self, stream):
        self.stream, self.parts = stream, []

    def write(self, text: str) -> int:
        self.parts.append(text)
        return self.stream.write(text)

    def flush(self) -> None:
        self.stream.flush()

    def getvalue(self) -> str:
        return "".join(self.parts)


def tee_stdout():
    """``with tee_stdout() as out:`` prints as usual and keeps a copy (``out.getvalue()``)."""
    import contextlib

    tee = _Tee(sys.stdout)

    @contextlib.contextmanager
    def manager():
        with contextlib.redirect_stdout(tee):
            yield tee

    return manager()


def results_argument(parser) -> None:
    """``--results FILE`` for a bench."""
    parser.add_argument("--results", type=Path, metavar="FILE",
                        help="also write what is printed into FILE's section for this bench (docs/results.md)")


def run_with_results(name: str, title: str, run, args) -> int:
    """``run(args)``; with ``args.results``, what it printed goes into that file's section ``name``."""
    if getattr(args, "results", None) is None:
        return run(args)
    with tee_stdout() as out:
        code = run(args)
    if code == 0:
        write_section(args.results, name, title, out.getvalue())
    return code
