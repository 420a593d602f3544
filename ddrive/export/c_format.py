"""Dependency-free C99: one header and one source file, weights as ``static const float``,
``void ddrive_actor(const float state[3], float action[2])``, no allocation, no mutable state.

What a run record says reaches the code only as numbers formatted from ints and floats, as
text escaped for the C comment it is written into (``c_comment_text``), or as an escaped string
literal (``c_string_literal``): a record is no signature, and a run id must never become code.

The export verifies the code by compiling it with strict flags into a small standalone program
(``CHECK_SOURCE``) and running that program in a child process on every checked state
(``CPolicy``): the generated code is never loaded into ddrive's own process."""

from __future__ import annotations

import math
import os
import re
import shutil
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np

from ddrive.errors import ConfigError, DDriveError
from ddrive.export.actor import PI, PI_FLOAT32, TWO_PI, DeployableActor

HEADER_NAME = "ddrive_actor.h"
SOURCE_NAME = "ddrive_actor.c"
CFLAGS = ["-std=c99", "-Wall", "-Wextra", "-Werror", "-O2"]
COMPILE_TIMEOUT_S = 300.0
"""How long compiling the check may take (a few tenths of a second in practice)."""
RUN_TIMEOUT_S = 300.0
"""How long the compiled check may take for one batch of inputs (milliseconds in practice)."""


# --- what a record may put into the C -------------------------------------------------------------


_TRIGRAPH_START = re.compile(r"\?\?")


def c_comment_text(text: object) -> str:
    """``text`` made harmless inside a C block comment: every character that is not printable
    ASCII (newlines, control characters, non-ASCII) and every backslash becomes ``?``, so are
    the ``/`` of ``*/`` and the ``*`` of ``/*``, and ``??`` (the start of a trigraph) becomes
    ``?_``. Ordinary text (a run id of ``[A-Za-z0-9._+-]``, JSON of names and numbers) is unchanged."""
    out = "".join(ch if " " <= ch <= "~" and ch != "\\" else "?" for ch in str(text))
    while "*/" in out or "/*" in out:
        out = out.replace("*/", "*?").replace("/*", "/?")
    return _TRIGRAPH_START.sub("?_", out)


def c_string_literal(text: object) -> str:
    """``text`` as a C string literal, quotes included: printable ASCII as itself, but ``"``,
    ``\\`` and ``?`` (trigraphs) escaped, every other byte of its UTF-8 as a three-digit octal escape."""
    out = ['"']
    for byte in str(text).encode("utf-8", "surrogatepass"):
        char = chr(byte)
        if char in '"\\?':
            out.append("\\" + char)
        elif 0x20 <= byte <= 0x7E:
            out.append(char)
        else:
            out.append(f"\\{byte:03o}")
    out.append('"')
    return "".join(out)


def _c_real(value: object, name: str) -> str:
    """A finite int or float as a C constant (``repr``: exact, and as the header always had it);
    anything else, a string above all, is refused."""
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise ConfigError(f"the C export's {name} must be a number, got {type(value).__name__} {value!r:.80}")
    if isinstance(value, (int, np.integer)):
        return str(int(value))
    number = float(value)
    if not math.isfinite(number):
        raise ConfigError(f"the C export's {name} must be a finite number, got {number!r}")
    return repr(number)


def _c_int(value: object, name: str) -> str:
    """An int as a C constant; anything else is refused."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise ConfigError(f"the C export's {name} must be an integer, got {type(value).__name__} {value!r:.80}")
    return str(int(value))


def _c_float(value: float) -> str:
    """A float32 literal that round-trips exactly (9 significant digits)."""
    return f"{float(value):.8e}f"


def _floats(values: np.ndarray) -> str:
    return ",\n    ".join(", ".join(_c_float(v) for v in chunk) for chunk in np.array_split(values.ravel(), max(1, values.size // 6)))


def header(actor: DeployableActor) -> str:
    meta = {key: c_comment_text(value) for key, value in actor.metadata.items()}
    robot = actor.config.robot
    return f"""/* ddrive actor {meta["run_id"]} (ddrive {meta["ddrive_version"]}), generated: do not edit.
 * Input type {meta["input_type"]}: action = {meta["action_names"]} in {meta["action_units"]}.
 * State layout {meta["state_layout"]}. Action limits {meta["action_limits"]} (null: unbounded).
 * Scaling and clipping are inside ddrive_actor(): its output is the physical action. */
#ifndef DDRIVE_ACTOR_H
#define DDRIVE_ACTOR_H

#define DDRIVE_STATE_DIM 3
#define DDRIVE_ACTION_DIM 2
#define DDRIVE_INPUT_IS_U {1 if actor.config.input_type.value == "U" else 0} /* 1: action = [omega, v]; 0: action = [omega_R, omega_L] */
#define DDRIVE_WHEEL_RADIUS {_c_real(robot.wheel_radius, "wheel_radius")} /* r (m) */
#define DDRIVE_HALF_TRACK {_c_real(robot.half_track, "half_track")} /* b (m) */
#define DDRIVE_DT {_c_real(robot.dt, "dt")} /* integration step of the model (s) */
#define DDRIVE_CONTROL_PERIOD {_c_real(actor.control_period, "control period")} /* call ddrive_actor every this many seconds and hold its action */
#define DDRIVE_CONTROL_STEPS {_c_int(actor.config.action_repeat, "action_repeat")} /* = DDRIVE_CONTROL_PERIOD / DDRIVE_DT: model steps per call */
{_robot_lines(actor)}
{_declaration(actor)}
#endif /* DDRIVE_ACTOR_H */
"""


def _robot_lines(actor: DeployableActor) -> str:
    """A named robot's preset and episode length (nothing for the paper's robot, whose header stays as it was)."""
    c = actor.config
    if c.robot_preset == "paper":
        return ""
    return (
        f"#define DDRIVE_ROBOT {c_string_literal(c.robot_preset)} /* the robot it was trained for */\n"
        f"#define DDRIVE_MAX_EPISODE_STEPS {_c_int(c.robot.max_episode_steps, 'max_episode_steps')} /* steps of DDRIVE_DT an episode lasted in training */\n"
    )


def _declaration(actor: DeployableActor) -> str:
    if not actor.last_actions:
        return """/* Map the state [theta, x, y] to the action. theta may be any real angle (rad): it is wrapped
 * to [-pi, pi) inside. Re-entrant: no allocation, no mutable state. */
void ddrive_actor(const float state[3], float action[2]);
"""
    layout = c_comment_text("; ".join(actor.input_layout()))
    return f"""#define DDRIVE_LAST_ACTIONS {_c_int(actor.last_actions, "last_actions")} /* the actions of the last calls it also takes */
#define DDRIVE_INPUT_DIM {_c_int(actor.input_dim, "input size")} /* = DDRIVE_STATE_DIM + DDRIVE_ACTION_DIM * DDRIVE_LAST_ACTIONS */

/* Map the input [theta, x, y, then the actions this function returned at its last
 * DDRIVE_LAST_ACTIONS calls, newest first; zeros at the start of a run] to the action.
 * Input layout: {layout}.
 * theta may be any real angle (rad): it is wrapped to [-pi, pi) inside. The caller keeps the
 * last actions (see examples/c_controller); the function itself has no mutable state. */
void ddrive_actor(const float input[DDRIVE_INPUT_DIM], float action[2]);
"""


def source(actor: DeployableActor) -> str:
    widest = max(w.shape[1] for w, _ in actor.weights)
    parts = [
        f"/* Generated by ddrive for run {c_comment_text(actor.run_id)}: do not edit.\n"
        " * Sums accumulate in DDRIVE_ACCUM (double by default, which ddrive verifies; define it as\n"
        " * float for a single-precision FPU, at the cost of float32 rounding in the sums). */\n"
        f'#include "{HEADER_NAME}"\n'
    ]
    parts.append("#include <math.h>\n")
    parts.append("\n#ifndef DDRIVE_ACCUM\n#define DDRIVE_ACCUM double\n#endif\n\n")
    for i, (w, b) in enumerate(actor.weights):
        parts.append(f"/* layer {i}: W{i}[i * {w.shape[1]} + j] is the weight from input i to output j */\n")
        parts.append(f"static const float W{i}[{w.size}] = {{\n    {_floats(w)}\n}};\n")
        parts.append(f"static const float B{i}[{w.shape[1]}] = {{\n    {_floats(b)}\n}};\n")
    if actor.bounded:
        parts.append(f"static const float LIMIT[2] = {{{_c_float(actor.limits[0])}, {_c_float(actor.limits[1])}}};\n")
    if actor.last_actions:
        scale = actor.last_action_scale
        parts.append(f"static const float LAST_SCALE[2] = {{{_c_float(scale[0])}, {_c_float(scale[1])}}}; /* what a last action is divided by */\n")
    parts.append(
        f"""
static void dense(const DDRIVE_ACCUM *in, int n_in, const float *w, const float *b, int n_out, int relu, DDRIVE_ACCUM *out)
{{
    int i, j;
    for (j = 0; j < n_out; ++j) {{
        DDRIVE_ACCUM acc = (DDRIVE_ACCUM)b[j];
        for (i = 0; i < n_in; ++i) {{
            acc += in[i] * (DDRIVE_ACCUM)w[i * n_out + j];
        }}
        out[j] = (relu && acc < 0) ? 0 : acc;
    }}
}}

/* theta folded into [-pi, pi) where |theta| > float32(pi), in double, then rounded to float
 * as the network saw it in training */
static float wrap_heading(float theta)
{{
    double t = (double)theta;
    if (fabs(t) > {PI_FLOAT32!r}) {{
        t = t - {TWO_PI!r} * floor((t + {PI!r}) / {TWO_PI!r});
    }}
    return (float)t;
}}

void ddrive_actor(const float {"input[DDRIVE_INPUT_DIM]" if actor.last_actions else "state[3]"}, float action[2])
{{
    DDRIVE_ACCUM s[{4 + 2 * actor.last_actions}], a[{widest}], h[{widest}];
    const float theta = wrap_heading({"input" if actor.last_actions else "state"}[0]);
    int k;
"""
    )
    if actor.last_actions:
        parts.append("    const float *state = input;\n")
    if actor.sincos:
        parts.append(
            "    s[0] = (DDRIVE_ACCUM)sin((double)theta); /* the observation [sin theta, cos theta, x, y] */\n"
            "    s[1] = (DDRIVE_ACCUM)cos((double)theta);\n"
            "    s[2] = (DDRIVE_ACCUM)state[1];\n    s[3] = (DDRIVE_ACCUM)state[2];\n"
        )
    else:
        parts.append("    s[0] = (DDRIVE_ACCUM)theta;\n    s[1] = (DDRIVE_ACCUM)state[1];\n    s[2] = (DDRIVE_ACCUM)state[2];\n")
    if actor.last_actions:
        first = 4 if actor.sincos else 3
        parts.append(
            f"    for (k = 0; k < 2 * DDRIVE_LAST_ACTIONS; ++k) {{ /* the last actions, over their scale (in float, as in training) */\n"
            f"        s[{first} + k] = (DDRIVE_ACCUM)(input[3 + k] / LAST_SCALE[k % 2]);\n    }}\n"
        )
    buffers = ["s", "a", "h"]
    last = len(actor.weights) - 1
    for i, (w, _) in enumerate(actor.weights):
        src = buffers[0] if i == 0 else buffers[1 + (i - 1) % 2]
        dst = buffers[1 + i % 2]
        parts.append(f"    dense({src}, {w.shape[0]}, W{i}, B{i}, {w.shape[1]}, {int(i < last)}, {dst});\n")
        if i == last and actor.bounded:
            parts.append(
                f"    for (k = 0; k < 2; ++k) {{\n        DDRIVE_ACCUM u = LIMIT[k] * tanh({dst}[k]);\n"
                "        action[k] = (float)(u > LIMIT[k] ? LIMIT[k] : (u < -LIMIT[k] ? -LIMIT[k] : u));\n    }\n"
            )
        elif i == last:
            parts.append(f"    for (k = 0; k < 2; ++k) {{\n        action[k] = (float){dst}[k];\n    }}\n")
    parts.append("}\n")
    return "".join(parts)


HARNESS = r"""#include <stdio.h>
#include "ddrive_actor.h"
#ifndef DDRIVE_INPUT_DIM
#define DDRIVE_INPUT_DIM DDRIVE_STATE_DIM
#endif
int main(void)
{
    float s[DDRIVE_INPUT_DIM], a[2];
    int i;
    for (;;) {
        for (i = 0; i < DDRIVE_INPUT_DIM; ++i) {
            if (scanf("%f", &s[i]) != 1) {
                return 0;
            }
        }
        ddrive_actor(s, a);
        printf("%.9g %.9g\n", a[0], a[1]);
    }
}
"""
"""A stdin/stdout program around the export: one input per line in (the state, then the last
actions if the model takes them), one action per line out."""


CHECK_SOURCE = r"""#include <stdio.h>
#include <stdlib.h>
#include "ddrive_actor.h"
#ifndef DDRIVE_INPUT_DIM
#define DDRIVE_INPUT_DIM DDRIVE_STATE_DIM
#endif
#define MAX_BATCH (1UL << 22)
int main(void)
{
    unsigned int n;
    for (;;) {
        size_t i;
        float *s, *a;
        if (fread(&n, sizeof n, 1, stdin) != 1) {
            return feof(stdin) ? 0 : 2;
        }
        if (n == 0 || n > MAX_BATCH) {
            return 4;
        }
        s = malloc(sizeof *s * DDRIVE_INPUT_DIM * n);
        a = malloc(sizeof *a * 2 * n);
        if (!s || !a || fread(s, sizeof *s * DDRIVE_INPUT_DIM, n, stdin) != n) {
            return 2;
        }
        for (i = 0; i < n; ++i) {
            ddrive_actor(s + DDRIVE_INPUT_DIM * i, a + 2 * i);
        }
        if (fwrite(a, sizeof *a * 2, n, stdout) != n || fflush(stdout) != 0) {
            return 3;
        }
        free(s);
        free(a);
    }
}
"""
"""The program the export's checks run (not part of the export), one child process for all
checks of an export: each request is a uint32 count n, then n float32 inputs of DDRIVE_INPUT_DIM
in binary on stdin; it reads the whole batch, then answers the n float32 actions on stdout,
exact to the bit."""

MAX_BATCH = 1 << 22
"""The most inputs one request may carry (the program's MAX_BATCH)."""

CHECK_NAME = "ddrive_actor_check"


def compiler() -> str:
    found = os.environ.get("CC") or shutil.which("gcc") or shutil.which("cc")
    if not found:
        raise DDriveError("the C export is verified by compiling it, and no C compiler was found (set CC)")
    return found


def _first_line(text: str) -> str:
    lines = [line for line in text.strip().splitlines() if line.strip()]
    return c_comment_text(lines[0][:300]) if lines else "no message"


class CPolicy:
    """The generated C, compiled with ``CFLAGS`` into a standalone checking program
    (``CHECK_SOURCE``) and run in a child process: states (n, 3) → actions (n, 2).

    Nothing of the generated code is loaded into this process. One child runs the program for
    every call, in its private build folder, with a minimal environment and a timeout per call. Use it as a context
    manager; the program and its build folder are removed on exit."""

    def __init__(self, files: dict[str, str]) -> None:
        self._folder = tempfile.TemporaryDirectory(prefix="ddrive-c-")
        root = Path(self._folder.name)
        self._program = root / CHECK_NAME
        self._child: subprocess.Popen[bytes] | None = None
        try:
            for name, text in files.items():
                if not isinstance(name, str) or "/" in name or name.startswith(".") or name in (CHECK_NAME, f"{CHECK_NAME}.c") or not name:
                    raise DDriveError(f"cannot check the C export: {name!r} is not a plain file name")
                (root / name).write_text(text)
            (root / f"{CHECK_NAME}.c").write_text(CHECK_SOURCE)
            sources = [str(root / f"{CHECK_NAME}.c"), str(root / SOURCE_NAME)]
            environment = {"PATH": os.environ.get("PATH", os.defpath), "LC_ALL": "C", "TMPDIR": str(root)}
            try:
                build = subprocess.run(
                    [compiler(), *CFLAGS, "-o", str(self._program), *sources, "-lm"],
                    cwd=root, env=environment, stdin=subprocess.DEVNULL, capture_output=True, text=True, errors="replace", timeout=COMPILE_TIMEOUT_S,
                )
            except subprocess.TimeoutExpired:
                raise DDriveError(f"the generated C code did not compile within {COMPILE_TIMEOUT_S:g} s") from None
            except OSError as error:
                raise DDriveError(f"the C export is verified by compiling it, and the compiler could not be run: {error.strerror or error}") from None
            if build.returncode != 0:
                raise DDriveError(f"the generated C code did not compile: {_first_line(build.stderr)}")
        except BaseException:
            self._folder.cleanup()
            raise

    def __call__(self, states: np.ndarray) -> np.ndarray:
        """Actions (n, 2) for inputs (n, DDRIVE_INPUT_DIM): states, with the last actions if the model takes them."""
        inputs = np.ascontiguousarray(states, dtype="=f4")
        if len(inputs) == 0:
            return np.zeros((0, 2))
        return np.concatenate([self._ask(inputs[i : i + MAX_BATCH]) for i in range(0, len(inputs), MAX_BATCH)])

    def _ask(self, inputs: np.ndarray) -> np.ndarray:
        """One request to the checking program, started on first use; its answer as float64."""
        import select

        if self._child is None:
            self._child = subprocess.Popen(
                [str(self._program)], stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, cwd=self._folder.name, env={"LC_ALL": "C"},
            )
        child = self._child
        assert child.stdin is not None and child.stdout is not None
        n = len(inputs)
        expected = n * 2 * np.dtype("=f4").itemsize
        deadline = time.monotonic() + RUN_TIMEOUT_S
        try:
            child.stdin.write(np.uint32(n).astype("=u4").tobytes() + inputs.tobytes())
            child.stdin.flush()
            answer = bytearray()
            while len(answer) < expected:
                ready, _, _ = select.select([child.stdout], [], [], max(0.0, deadline - time.monotonic()))
                chunk = os.read(child.stdout.fileno(), expected - len(answer)) if ready else b""
                if not chunk:
                    break
                answer += chunk
        except OSError:
            answer = bytearray()
        if len(answer) != expected:
            self._stop()
            why = "no answer in time" if time.monotonic() >= deadline else f"{len(answer)} bytes of actions instead of {expected}"
            raise DDriveError(f"the compiled C check failed ({why})")
        return np.frombuffer(bytes(answer), dtype="=f4").reshape(n, 2).astype(np.float64)

    def _stop(self) -> None:
        if self._child is not None:
            self._child.kill()
            self._child.wait()
            for stream in (self._child.stdin, self._child.stdout):
                if stream is not None:
                    stream.close()
            self._child = None

    def __enter__(self) -> CPolicy:
        return self

    def __exit__(self, *exc) -> None:
        self._stop()
        self._folder.cleanup()


def files(actor: DeployableActor) -> dict[str, str]:
    return {HEADER_NAME: header(actor), SOURCE_NAME: source(actor)}
