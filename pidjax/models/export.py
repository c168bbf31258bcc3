"""A discrete PID as source code for the controller that runs it: one
update function, its state, the coefficients and the limits, in plain C99
or plain Python, with no dependency (not even ``math.h``).

The code executes :class:`pidjax.DiscretePID`'s difference equations in the
same order of operations, so that it reproduces the controller's sequence
to round-off (the tests compile the C with the system's compiler and check
it against pidjax's sampled-data simulation to 1e-9).
"""

from __future__ import annotations

import keyword
import math
import pathlib
import re

from pidjax.models.discrete import DiscretePID

LANGUAGES = ("c", "python")


def _literal(value: float) -> str:
    """A double's shortest round-tripping decimal, valid C and Python."""
    if not math.isfinite(value):
        raise ValueError(f"a coefficient of the controller is not finite: {value!r}")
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
    """The constants the code names, each written once."""
    values = controller.coefficients()
    numbers = {
        "KP": values["kp"],
        "B": values["setpoint_weight"],
        "C": values["derivative_setpoint_weight"],
        "INTEGRAL_NOW": values["integral_now"],
        "INTEGRAL_LATER": values["integral_later"],
        "KI": controller.ki,
        "DECAY": values["derivative_decay"],
        "GAIN": values["derivative_gain"],
        "TS": controller.sample_time,
        "TRACKING": controller.tracking_time,
    }
    low, high = controller.output_limits
    # A side without a limit is not clipped.
    if math.isfinite(low):
        numbers["U_MIN"] = low
    if math.isfinite(high):
        numbers["U_MAX"] = high
    return numbers


def _used(numbers: dict, lines: list[str]) -> dict:
    """The constants of ``numbers`` that ``lines`` read."""
    text = "\n".join(lines)
    return {key: value for key, value in numbers.items() if re.search(rf"\b{key}\b", text)}


def _init(controller: DiscretePID, c: bool) -> list[str]:
    """The state at rest (see :meth:`DiscretePID.initial_state`), in C or Python syntax."""
    end, state = (";", "s->") if c else ("", "self.")
    held = "u - (INTEGRAL_NOW + INTEGRAL_LATER) * (r - y)" if controller.form == "velocity" else "u"
    return [
        f"{state}integral = u - KP * (B * r - y) - INTEGRAL_NOW * (r - y){end}",
        f"{state}derivative = 0.0{end}",
        f"{state}error_c = C * r - y{end}",
        f"{state}error = r - y{end}",
        f"{state}setpoint = r{end}",
        f"{state}measurement = y{end}",
        f"{state}output = {held}{end}",
    ]


def _body(controller: DiscretePID, numbers: dict, c: bool, sign: str = "sign") -> list[str]:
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
    limited = "U_MIN" in numbers or "U_MAX" in numbers

    def clip(name):
        if c:
            low = [f"if ({name} < U_MIN) {name} = U_MIN;"] if "U_MIN" in numbers else []
            return low + ([f"if ({name} > U_MAX) {name} = U_MAX;"] if "U_MAX" in numbers else [])
        clipped = name
        if "U_MIN" in numbers:
            clipped = f"max({clipped}, U_MIN)"
        if "U_MAX" in numbers:
            clipped = f"min({clipped}, U_MAX)"
        return [f"{name} = {clipped}"] if limited else []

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
        later = "integral + INTEGRAL_LATER * e"
        if controller.antiwindup == "back-calculation":
            lines.append(f"{state}integral = {later} + TS * (u - unsaturated) / TRACKING{end}")
        elif not limited:
            lines.append(f"{state}integral = {later}{end}")
        else:
            pushing = f"u != unsaturated {'&&' if c else 'and'} {sign}(KI * e) == {sign}(unsaturated - u)"
            if c:
                lines.append(f"{state}integral = ({pushing}) ? {state}integral : {later};")
            else:
                lines.append(f"{state}integral = {state}integral if {pushing} else {later}")
    lines += [
        f"{state}derivative = derivative{end}",
        f"{state}error_c = e_c{end}",
        f"{state}error = e{end}",
        f"{state}setpoint = r{end}",
        f"{state}measurement = y{end}",
        f"{state}output = u{end}",
    ]
    return lines


def _clamps(controller: DiscretePID, numbers: dict) -> bool:
    """Whether the update tests the sign of the error (clamping at a limit)."""
    limited = "U_MIN" in numbers or "U_MAX" in numbers
    return limited and controller.antiwindup == "clamping" and controller.form != "velocity"


def _c_source(controller: DiscretePID, prefix: str) -> str:
    numbers = _coefficients(controller)
    init = _init(controller, c=True)
    body = _body(controller, numbers, c=True, sign=f"{prefix}_sign")
    numbers = _used(numbers, init + body)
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
    # static inline: a header's functions that a file does not call raise no warning.
    sign = (
        [f"static inline int {prefix}_sign(double x) {{ return (x > 0) - (x < 0); }}", ""]
        if _clamps(controller, numbers)
        else []
    )
    init = [
        "/* The state of a controller at rest: its next update with r and y outputs u. */",
        f"static inline void {prefix}_init({prefix}_state *s, double r, double y, double u)",
        "{",
        *[f"    {line}" for line in init],
        "}",
    ]
    update = [
        "/* One sample: the controller's output for the setpoint r and the measured output y. */",
        f"static inline double {prefix}_update({prefix}_state *s, double r, double y)",
        "{",
        *[f"    {line}" for line in body],
        "    return u;",
        "}",
    ]
    lines = head + constants + [""] + state + [""] + sign + [named(line) for line in init + [""] + update]
    return "\n".join(lines + ["", "#endif", ""])


def _python_source(controller: DiscretePID, name: str) -> str:
    numbers = _coefficients(controller)
    init, body = _init(controller, c=False), _body(controller, numbers, c=False)
    numbers = _used(numbers, init + body)
    head = ['"""A discrete-time PID, generated by pidjax.export.', "", *_summary(controller), '"""', ""]
    constants = [f"{key} = {_literal(value)}" for key, value in numbers.items()]
    sign = ["", "", "def sign(x):", "    return int(x > 0) - int(x < 0)"] if _clamps(controller, numbers) else []
    lines = [
        "",
        "",
        f"class {name}:",
        '    """The controller\'s state and its update, once per sample time."""',
        "",
        "    def __init__(self, r=0.0, y=0.0, u=0.0):",
        '        """At rest: the next update with r and y outputs u."""',
        *[f"        {line}" for line in init],
        "",
        "    def update(self, r, y):",
        '        """The output for the setpoint r and the measured output y."""',
        *[f"        {line}" for line in body],
        "        return u",
        "",
    ]
    return "\n".join(head + constants + sign + lines)


# The Python module's own names, which its class may not take.
_MODULE_NAMES = {"KP", "B", "C", "INTEGRAL_NOW", "INTEGRAL_LATER", "KI", "DECAY", "GAIN", "TS", "TRACKING"}
_MODULE_NAMES |= {"U_MIN", "U_MAX", "sign", "min", "max", "int"}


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
    if not isinstance(name, str) or not name.isidentifier() or not name.isascii() or keyword.iskeyword(name):
        raise ValueError(f"name must be an ASCII identifier that is not a keyword, such as 'pid'; got {name!r}")
    if language == "python" and name in _MODULE_NAMES:
        raise ValueError(f"name must not be one of the module's own names {sorted(_MODULE_NAMES)}; got {name!r}")
    source = _c_source(controller, name) if language == "c" else _python_source(controller, name)
    if path is not None:
        try:
            pathlib.Path(path).write_text(source)
        except OSError as error:
            raise ValueError(f"cannot write {str(path)!r}: {error.strerror}") from None
    return source
