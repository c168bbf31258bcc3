"""The result of an identification, its plot, and plants as JSON (so that
``pidjax tune --plant fit.json`` takes what ``pidjax identify`` wrote)."""

from __future__ import annotations

import json
import math
import pathlib
from dataclasses import dataclass, field

import numpy as np

from pidjax.identification.response import model_output
from pidjax.identification.structures import Structure, coefficients
from pidjax.models.linear import TransferFunction
from pidjax.models.plants import FOPDT, IPDT, SOPDT

_PLANT_TYPES = {"FOPDT": FOPDT, "SOPDT": SOPDT, "IPDT": IPDT}


def plant_dict(plant) -> dict:
    """A plant as plain JSON values: its type and fields."""
    if isinstance(plant, tuple(_PLANT_TYPES.values())):
        return {"type": type(plant).__name__, **{k: float(v) for k, v in plant._asdict().items()}}
    if isinstance(plant, TransferFunction):
        return {
            "type": "TransferFunction",
            "num": [float(v) for v in np.asarray(plant.num)],
            "den": [float(v) for v in np.asarray(plant.den)],
            "delay": float(plant.delay),
        }
    raise ValueError(f"plant must be an FOPDT, SOPDT, IPDT or TransferFunction to write as JSON; got {plant!r}")


def load_plant(source):
    """The plant of a JSON file or mapping: an identification's (its
    ``"plant"`` entry) or a plant's own (:func:`plant_dict`)."""
    if isinstance(source, (str, pathlib.Path)):
        path = pathlib.Path(source)
        try:
            source = json.loads(path.read_text())
        except OSError as error:
            raise ValueError(f"cannot read the plant file {str(path)!r}: {error.strerror}") from None
        except json.JSONDecodeError as error:
            raise ValueError(f"the plant file {str(path)!r} is not JSON: {error}") from None
    if not isinstance(source, dict):
        raise ValueError(f"a plant must be a JSON object; got {type(source).__name__}")
    entry = source.get("plant", source)
    kind = entry.get("type") if isinstance(entry, dict) else None
    try:
        if kind in _PLANT_TYPES:
            cls = _PLANT_TYPES[kind]
            return cls(**{k: float(entry[k]) for k in cls._fields})
        if kind == "TransferFunction":
            return TransferFunction(np.array(entry["num"], float), np.array(entry["den"], float), float(entry["delay"]))
    except (KeyError, TypeError) as error:
        raise ValueError(f"the {kind} plant lacks or garbles its field {error}") from None
    raise ValueError(f"a plant's 'type' must be one of FOPDT, SOPDT, IPDT, TransferFunction; got {kind!r}")


@dataclass(frozen=True)
class Identification:
    """A plant fitted to a record (see :func:`pidjax.identify`).

    Attributes:
        plant: the fitted plant (``FOPDT``, ``SOPDT``, ``IPDT`` or a
            ``TransferFunction``), ready for ``tune`` or ``evaluate``.
        model, form: the structure's name and its form in words.
        parameters: every fitted value by name: the plant's, ``delay``,
            ``output_at_rest`` (the output's level before the record) and,
            for an integrating plant, ``initial_slope`` (its drift, output
            per second, while the input is off balance).
        standard_errors: their standard errors, from the Jacobian at the
            optimum, ``s^2 (J^T J)^-1`` with ``s^2`` the residual's variance
            (white noise assumed; a fixed delay has None, a parameter the
            data do not determine ``inf``).
        covariance, covariance_names: the covariance and its order.
        residual_rms: the root mean square of the residual. r_squared:
            ``1 - RSS / sum (y - mean y)^2``. noise: the output noise's
            deviation estimated from the data alone, to compare with it.
        times, inputs, outputs, fitted: the record and the model's output.
        input_at_rest: ``u[0]``, the input's value before the record.
        iterations, converged: the winning start's search: its
            Levenberg-Marquardt iterations, and whether it ended on a step
            that lowered the cost by less than a part in 1e10 (not on a
            stall, where no step lowered it, or on the iteration limit).
        max_delay: the bound on the delay; a delay on it is suspect.
    """

    plant: object
    model: str
    form: str
    parameters: dict
    standard_errors: dict
    covariance: np.ndarray = field(repr=False)
    covariance_names: tuple = ()
    residual_rms: float = 0.0
    r_squared: float = 0.0
    noise: float = 0.0
    times: np.ndarray = field(repr=False, default=None)
    inputs: np.ndarray = field(repr=False, default=None)
    outputs: np.ndarray = field(repr=False, default=None)
    fitted: np.ndarray = field(repr=False, default=None)
    input_at_rest: float = 0.0
    iterations: int = 0
    converged: bool = True
    max_delay: float = math.inf
    spec: Structure = field(repr=False, default=None)

    def predict(self, t, u):
        """The fitted model's output for the input ``u`` at the times ``t``
        (held between samples), the plant at rest at ``u[0]`` before
        ``t[0]``: a stable plant's output there is the fitted level plus its
        static gain times ``u[0] - input_at_rest``; an integrating plant's is
        the level, drifting at the fitted slope (its balance is unknown)."""
        import jax
        import jax.numpy as jnp

        t, u = np.asarray(t, float), np.asarray(u, float)
        if t.ndim != 1 or t.shape != u.shape or t.size < 2 or not (np.diff(t) > 0).all():
            raise ValueError("t and u must be one-dimensional, of one length >= 2, with t increasing strictly")
        with jax.enable_x64(True):
            natural = jnp.asarray([self.parameters[k] for k in (*self.spec.names, "delay", "output_at_rest")])
            if self.spec.integrating:
                natural = jnp.concatenate([natural, jnp.asarray([self.parameters["initial_slope"]])])
            output = np.asarray(model_output(self.spec, natural, jnp.asarray(t - t[0]), jnp.asarray(u - u[0])))
        if not self.spec.integrating:
            num, den = coefficients(self.spec, np.asarray(natural[: len(self.spec.names)]))
            output = output + float(num[-1] / den[-1]) * (u[0] - self.input_at_rest)
        return output

    def to_dict(self) -> dict:
        """The fit as plain JSON values (without the record)."""
        return {
            "model": self.model,
            "form": self.form,
            "plant": plant_dict(self.plant),
            "parameters": self.parameters,
            "standard_errors": self.standard_errors,
            "residual_rms": self.residual_rms,
            "r_squared": self.r_squared,
            "noise": self.noise,
            "samples": int(self.times.size),
            "input_at_rest": self.input_at_rest,
            "iterations": self.iterations,
            "converged": self.converged,
        }

    def save(self, path) -> pathlib.Path:
        """Write :meth:`to_dict` as JSON to ``path``; ``pidjax tune --plant path`` reads it."""
        path = pathlib.Path(path)
        path.write_text(json.dumps(self.to_dict(), indent=2) + "\n")
        return path

    def __str__(self) -> str:
        lines = [f"{self.model}: {self.form}"]
        for name, value in self.parameters.items():
            error = self.standard_errors.get(name)
            spread = "(fixed)" if error is None else f"+- {error:.3g}"
            lines.append(f"  {name:>16} = {value:.6g} {spread}")
        # The plant as tune takes it (an SOPDT's two lags, not its time
        # constant and damping), as plant.json holds it.
        fields = plant_dict(self.plant)
        kind = fields.pop("type")
        text = ", ".join(
            f"{k} {[float(f'{c:.4g}') for c in v] if isinstance(v, list) else f'{v:.4g}'}" for k, v in fields.items()
        )
        lines.append(f"  plant: {kind}({text})")
        lines.append(
            f"  R^2 = {self.r_squared:.6f}, residual rms {self.residual_rms:.3g} "
            f"(noise estimate {self.noise:.3g}), {self.times.size} samples"
        )
        return "\n".join(lines)

    def plot(self, ax=None):
        """The data against the model (the output, the residual, the input)
        on three axes sharing time; ``ax`` three axes to draw on, or None
        for a new figure. Returns the figure."""
        import matplotlib.pyplot as plt

        if ax is None:
            fig, ax = plt.subplots(3, 1, sharex=True, figsize=(7, 6), height_ratios=(3, 1, 1.5))
        else:
            fig = ax[0].figure
        output, residual, inputs = ax
        output.plot(self.times, self.outputs, ".", ms=2, color="0.55", label="data")
        output.plot(self.times, self.fitted, "-", color="C0", lw=1.5, label=f"{self.model} model")
        output.set_ylabel("output y")
        output.legend(loc="best")
        details = ", ".join(f"{k} {v:.3g}" for k, v in self.parameters.items() if k != "output_at_rest")
        output.set_title(f"{details}; R$^2$ = {self.r_squared:.4f}", fontsize=9)
        residual.plot(self.times, self.outputs - self.fitted, ".", ms=2, color="C3")
        residual.axhline(0.0, color="0.3", lw=0.8)
        residual.set_ylabel("residual")
        inputs.step(self.times, self.inputs, where="post", color="C2")
        inputs.set_ylabel("input u")
        inputs.set_xlabel("time (s)")
        fig.align_ylabels(ax)
        return fig
