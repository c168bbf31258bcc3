"""A discrete PID as source code for the controller that runs it: one
update function, its state, the coefficients and the limits, in plain C99
or plain Python, with no dependency (not even ``math.h``).

The code executes :class:`pidjax.DiscretePID`'s difference equations in the
same order of operations, so that it reproduces the controller's sequence
to round-off (the tests compile the C with the system's compiler and check
it against pidjax's sampled-data simulation to 1e-9).
"""

from __future__ import annotations

import math
import pathlib
import re

from pidjax.models.discrete import DiscretePID

LANGUAGES = ("c", "python")


def _literal(value: float) -> str:
    """A double's shortest round-tripping decimal, valid C and Python."""
    text = repr(float(value))
    return text if any(ch in text for ch in ".en") else text + ".0"


def _summary(controller: DiscretePID) -> list[str]:
    low, high = controller.output_limits
    limits = "none" if math.isinf(low) and math.isinf(high) else f"[{low!r}, {high!r}]"
    return [
        f"Kp = {controller.kp!r}, Ki = {controller.ki!r}, Kd = {controller.kd!r}, "
        f"sample time {controller.sample_time!r} s",
        f"derivative filter {controller.filter_time!r} s, setpoint weights b = {controller.setpoint_weight!r}, "
        f"c = {controller.derivative_setpoint_weight!r}",
        f"integral {controller.integral_method}, derivative {controller.derivative_method}, {controller.form} form",
        f"output limits {limits}"
        + ("" if controller.form == "velocity" or limits == "none" else f", anti-windup {controller.antiwindup}"),
        "Call update once per sample time with the setpoint r and the measured output y; it returns u.",
    ]


def _coefficients(controller: DiscretePID) -> dict:
    values = controller.coefficients()
    numbers = {
        "KP": values["kp"],
        "B": values["setpoint_weight"],
        "C": values["derivative_setpoint_weight"],
        "INTEGRAL_NOW": values["integral_now"],
        "INTEGRAL_LATER": values["integral_later"],
        "INCREMENT": controller.sample_time * controller.ki,
        "KI": controller.ki,
        "DECAY": values["derivative_decay"],
        "GAIN": values["derivative_gain"],
        "TS": controller.sample_time,
        "TRACKING": controller.tracking_time,
    }
    low, high = controller.output_limits
    limited = not (math.isinf(low) and math.isinf(high))
    if limited:
        numbers["U_MIN"], numbers["U_MAX"] = low, high
    return numbers, limited


def _body(controller: DiscretePID, limited: bool, c: bool, sign: str = "sign") -> list[str]:
    """The update's statements, in C or Python syntax (``c``); names as in
    :meth:`DiscretePID.update`."""
    end = ";" if c else ""
    state = "s->" if c else "self."
    decl = "double " if c else ""
    lines = [
        f"{decl}e = r - y{end}",
        f"{decl}e_c = C * r - y{end}",
        f"{decl}derivative = DECAY * {state}derivative + GAIN * (e_c - {state}error_c){end}",
    ]
    low_clip = "U_MIN" if limited else None

    def clip(name):
        if low_clip is None:
            return []
        if c:
            return [f"if ({name} < U_MIN) {name} = U_MIN;", f"if ({name} > U_MAX) {name} = U_MAX;"]
        return [f"{name} = min(max({name}, U_MIN), U_MAX)"]

    if controller.form == "velocity":
        lines += [
            f"{decl}u = {state}output + KP * (B * (r - {state}setpoint) - (y - {state}measurement))"
            f" + INTEGRAL_NOW * e + INTEGRAL_LATER * {state}error + derivative - {state}derivative{end}",
            *clip("u"),
        ]
    else:
        lines += [
            f"{decl}integral = {state}integral + INTEGRAL_NOW * e{end}",
            f"{decl}unsaturated = KP * (B * r - y) + integral + derivative{end}",
            f"{decl}u = unsaturated{end}",
            *clip("u"),
        ]
        if controller.antiwindup == "clamping":
            if limited:
                pushing = f"u != unsaturated {'&&' if c else 'and'} {sign}(KI * e) == {sign}(unsaturated - u)"
                lines.append(f"{'int' if c else ''} pushing = {pushing}{end}".lstrip())
            else:
                lines.append(f"{'int ' if c else ''}pushing = {'0' if c else 'False'}{end}")
            if controller.integral_method == "forward":
                then, otherwise = f"{state}integral", f"{state}integral + INCREMENT * e"
            else:
                then, otherwise = f"{state}integral", "integral + INTEGRAL_LATER * e"
            if c:
                lines.append(f"{state}integral = pushing ? {then} : {otherwise};")
            else:
                lines.append(f"{state}integral = {then} if pushing else {otherwise}")
        elif controller.integral_method == "forward":
            lines.append(f"{state}integral = {state}integral + TS * (KI * e + (u - unsaturated) / TRACKING){end}")
        else:
            lines.append(f"{state}integral = integral + INTEGRAL_LATER * e + TS * (u - unsaturated) / TRACKING{end}")
    lines += [
        f"{state}derivative = derivative{end}",
        f"{state}error_c = e_c{end}",
        f"{state}error = e{end}",
        f"{state}setpoint = r{end}",
        f"{state}measurement = y{end}",
        f"{state}output = u{end}",
    ]
    return lines


def _c_source(controller: DiscretePID, prefix: str) -> str:
    numbers, limited = _coefficients(controller)
    # The coefficients as constants of the prefix's own names, so that the
    # header collides with nothing of the code that includes it.
    names = {key: f"{prefix}_{key.lower()}" for key in numbers}
    pattern = re.compile(r"\b(" + "|".join(names) + r")\b")

    def named(line):
        return pattern.sub(lambda match: names[match[1]], line)

    head = ["/* A discrete-time PID, generated by pidjax.export.", *[f" * {line}" for line in _summary(controller)]]
    head += [" */", "", f"#ifndef {prefix.upper()}_H", f"#define {prefix.upper()}_H", ""]
    constants = [f"static const double {names[key]} = {_literal(value)};" for key, value in numbers.items()]
    state = [
        "typedef struct {",
        "    double integral, derivative, error_c, error, setpoint, measurement, output;",
        f"}} {prefix}_state;",
    ]
    clamping = limited and controller.antiwindup == "clamping" and controller.form != "velocity"
    sign = [f"static int {prefix}_sign(double x) {{ return (x > 0) - (x < 0); }}", ""] if clamping else []
    init = [
        "/* The state of a controller at rest: its last sample saw r and y and gave u. */",
        f"static void {prefix}_init({prefix}_state *s, double r, double y, double u)",
        "{",
        "    s->integral = u - KP * (B * r - y) - INTEGRAL_NOW * (r - y);",
        "    s->derivative = 0.0;",
        "    s->error_c = C * r - y;",
        "    s->error = r - y;",
        "    s->setpoint = r;",
        "    s->measurement = y;",
        "    s->output = u;",
        "}",
    ]
    update = [
        "/* One sample: the controller's output for the setpoint r and the measured output y. */",
        f"static double {prefix}_update({prefix}_state *s, double r, double y)",
        "{",
        *[f"    {line}" for line in _body(controller, limited, c=True, sign=f"{prefix}_sign")],
        "    return u;",
        "}",
    ]
    lines = head + constants + [""] + state + [""] + sign + [named(line) for line in init + [""] + update]
    return "\n".join(lines + ["", "#endif", ""])


def _python_source(controller: DiscretePID, name: str) -> str:
    numbers, limited = _coefficients(controller)
    head = ['"""A discrete-time PID, generated by pidjax.export.', "", *_summary(controller), '"""', ""]
    constants = [f"{key} = {_literal(value)}" for key, value in numbers.items()]
    sign = (
        []
        if not (limited and controller.antiwindup == "clamping" and controller.form != "velocity")
        else [
            "",
            "",
            "def sign(x):",
            "    return int(x > 0) - int(x < 0)",
        ]
    )
    body = [
        "",
        "",
        f"class {name}:",
        '    """The controller\'s state and its update, once per sample time."""',
        "",
        "    def __init__(self, r=0.0, y=0.0, u=0.0):",
        '        """At rest: the last sample saw r and y and gave u."""',
        "        self.integral = u - KP * (B * r - y) - INTEGRAL_NOW * (r - y)",
        "        self.derivative = 0.0",
        "        self.error_c = C * r - y",
        "        self.error = r - y",
        "        self.setpoint = r",
        "        self.measurement = y",
        "        self.output = u",
        "",
        "    def update(self, r, y):",
        '        """The output for the setpoint r and the measured output y."""',
        *[f"        {line}" for line in _body(controller, limited, c=False)],
        "        return u",
        "",
    ]
    return "\n".join(head + constants + sign + body)


def export(controller: DiscretePID, language: str = "c", path=None, *, name: str = "pid") -> str:
    """The source of a small, dependency-free controller for ``controller``.

    Args:
        controller: a :class:`pidjax.DiscretePID` (``pidjax.discretize`` or
            ``Tuning.discretize``).
        language: ``"c"`` (a header with ``NAME_state``, ``NAME_init`` and
            ``NAME_update``; C99, no includes) or ``"python"`` (a module with
            the class ``NAME``, whose ``update(r, y)`` returns ``u``).
        path: where to write it as well, or None.
        name: the C prefix, or the Python class's name (an identifier).

    Returns:
        the source text.
    """
    if not isinstance(controller, DiscretePID):
        raise ValueError(
            f"controller must be a pidjax.DiscretePID (pidjax.discretize); got {type(controller).__name__}"
        )
    if language not in LANGUAGES:
        raise ValueError(f"language must be one of {LANGUAGES}; got {language!r}")
    if not isinstance(name, str) or not name.isidentifier():
        raise ValueError(f"name must be an identifier, such as 'pid'; got {name!r}")
    source = _c_source(controller, name) if language == "c" else _python_source(controller, name)
    if path is not None:
        try:
            pathlib.Path(path).write_text(source)
        except OSError as error:
            raise ValueError(f"cannot write {str(path)!r}: {error.strerror}") from None
    return source
