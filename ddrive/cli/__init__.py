"""The ``ddrive`` command line: a thin layer that parses, calls one library function, and formats.

Heavy imports (torch, pyarrow, matplotlib) happen inside the commands, so ``ddrive --help``
stays fast. ``ErrorBoundaryGroup`` is the one place where library errors become exit codes.
"""

from __future__ import annotations

import errno
import logging
from typing import cast

import typer
from typer.core import TyperGroup

from ddrive.errors import DDriveError, printable


class _PrintableFormatter(logging.Formatter):
    def format(self, record: logging.LogRecord) -> str:
        return printable(super().format(record)).replace("\n", " ")


def _fail(message: str, code: int) -> typer.Exit:
    """Print a one-line error to stderr and return the Exit to raise."""
    first_line = printable(" ".join(message.split()))
    typer.echo(f"error: {first_line}", err=True)
    return typer.Exit(code)


_USAGE_ERROR = cast("type[Exception]", typer.BadParameter.__mro__[1])
"""click's UsageError (vendored by newer Typer): bad options, values and commands."""


def _usage_failure(error: Exception) -> typer.Exit:
    where = getattr(error, "ctx", None)
    if type(error).__name__ == "NoArgsIsHelpError" and where is not None:  # a bare group: its help, exit 2
        typer.echo(where.get_help())
        return typer.Exit(2)
    hint = f" (see {where.command_path} --help)" if where is not None else ""
    message = error.format_message().replace("Value error, ", "")  # type: ignore[attr-defined]  # Typer's pydantic wording
    return _fail(f"{message}{hint}", 2)


class ErrorBoundaryGroup(TyperGroup):
    """Turns expected library errors and bad command lines into a one-line message and an
    exit code, never a traceback."""

    def parse_args(self, ctx: typer.Context, args: list[str]) -> list[str]:  # type: ignore[override]
        """The top-level options (``ddrive --bogus``) fail here, before ``invoke``."""
        try:
            return super().parse_args(ctx, args)
        except _USAGE_ERROR as error:
            raise _usage_failure(error) from None

    def invoke(self, ctx: typer.Context):  # type: ignore[override]
        try:
            return super().invoke(ctx)
        except _USAGE_ERROR as error:
            raise _usage_failure(error) from None
        except DDriveError as error:
            raise _fail(str(error), error.exit_code) from None
        except OSError as error:
            if error.errno == errno.EPIPE:
                raise typer.Exit(1) from None
            where = f": {error.filename}" if error.filename else ""
            raise _fail(f"{error.strerror or error}{where}", 1) from None
        except KeyboardInterrupt:
            raise _fail("interrupted", 130) from None


app = typer.Typer(
    cls=ErrorBoundaryGroup,
    name="ddrive",
    help="Teach a differential-drive robot to park at a goal pose with DDPG (Bernat et al., 2022).",
    no_args_is_help=True,
    add_completion=True,  # --install-completion / --show-completion for bash, zsh, fish, PowerShell
    pretty_exceptions_enable=False,
    rich_markup_mode=None,  # plain help pages: wrapped at the terminal's width, no option name cut
    context_settings={"help_option_names": ["-h", "--help"]},
)


def _print_version(value: bool) -> None:
    if value:
        from importlib.metadata import PackageNotFoundError, version

        try:
            typer.echo(f"ddrive {version('ddrive')}")
        except PackageNotFoundError:  # run from a source tree that was never installed
            typer.echo("ddrive (not installed)")
        raise typer.Exit()


@app.callback()
def _top(
    version: bool = typer.Option(False, "--version", callback=_print_version, is_eager=True, help="Print ddrive's version and exit."),
) -> None:
    """Teach a differential-drive robot to park at a goal pose with DDPG (Bernat et al., 2022)."""


def _register_commands() -> None:
    from ddrive.cli import (
        env_cmd,
        eval_cmd,
        export_cmd,
        play_cmd,
        report_cmd,
        run_cmd,
        store_cmd,
        sweep_cmd,
    )
    from ddrive.cli.help import PanelCommand

    for name, function, short_help in (
        ("train", run_cmd.train, "Train one run into the store (it resumes after a kill)."),
        ("eval", eval_cmd.evaluate, "Validate runs or a controller, or run a scenario suite."),
        ("sweep", sweep_cmd.sweep, "Train and validate a grid of runs (rerun to resume)."),
        ("report", report_cmd.report, "The paper's tables and figures, or a recipe comparison."),
        ("export", export_cmd.export, "A run's actor as ONNX, TorchScript or C, checked."),
        ("play", play_cmd.play, "Watch a trained run park: a GIF or MP4, and a log with its path."),
    ):
        app.command(name=name, cls=PanelCommand, short_help=short_help)(function)
    app.add_typer(store_cmd.app, name="store")
    app.add_typer(env_cmd.app, name="env", short_help="Explore the environment: roll out actions, see rewards.")


_register_commands()


def main() -> None:
    """Console-script entry point: library warnings go to stderr as ``warning: …`` lines."""
    handler = logging.StreamHandler()
    handler.setFormatter(_PrintableFormatter("warning: %(message)s"))
    logger = logging.getLogger("ddrive")
    logger.addHandler(handler)
    logger.setLevel(logging.WARNING)
    app(prog_name="ddrive")


if __name__ == "__main__":  # pragma: no cover
    main()
