"""Registries: one table per kind of component of the loop, name → component.

Kinds (:data:`KINDS`) and the parameter that picks each one's component (:data:`PARAMETER`):

- ``controller`` (parameter ``controller``): ``f(ref, qh, v, cos_th, sin_th, p) -> (v', w)``,
  ``ref`` the reference's flat output (:class:`jaxsim.model.paths.Flat`), ``qh`` the estimated
  pose (:class:`jaxsim.model.plant.Pose`), ``v`` the compensator state, cos/sin of θ̂, ``p``
  the :class:`~jaxsim.model.params.Params` (a component's own parameters: ``p.extra[name]``);
- ``estimator`` (parameter ``w_source``): a delay-estimator form, an object with the methods
  of :class:`jaxsim.model.estimator_forms.Form`;
- ``trajectory`` (parameter ``trajectory``): ``f(p, t) -> Flat``;
- ``noise`` (parameter ``noise_model``): ``f(key, i, channel, std, bound, dtype) -> n``, sample
  ``i`` of one channel of a trial's measurement noise;
- ``integrator`` (parameter ``integrator``): the time-stepping scheme of the whole loop,
  ``f(stage) -> (q, qh, v, x, tau_hat)`` over :func:`jaxsim.model.loop.rhs`
  (:mod:`jaxsim.model.integrators`), registered with ``stages``, its evaluations of the
  right-hand side a step (default 1);
- ``metric``: a per-cell map of a sweep, ``f(outcome) -> array`` over a cell's trials (every
  registered metric is computed and written to each new sweep file, no parameter picks one;
  a file's maps are those it records, :func:`jaxsim.engine.sweep_file.map_names`).

Every component is pure JAX (a metric: NumPy) of the shapes above. The parameter choices,
``docs/parameters.md``, the file fingerprint and the maps are derived from these tables. A
built-in component is its own module plus one line of :func:`_builtins`, named there as
``"module:attribute"`` and imported at trace time only, so that the tables (and with them the
parameters) are known without importing JAX. Components from outside the package register
with :func:`register` (``jaxsim.register``), in a module a study names under ``components``
(:func:`import_modules`). This module imports nothing of jaxsim but :mod:`jaxsim.errors`.
"""

from __future__ import annotations

import importlib
import re
import sys
from dataclasses import dataclass, field
from typing import Any, Callable, Iterator, Mapping

from ..errors import JaxsimError

KINDS = ("controller", "estimator", "trajectory", "noise", "integrator", "metric")
# the parameter whose value names a kind's component
PARAMETER = {"controller": "controller", "estimator": "w_source", "trajectory": "trajectory",
             "noise": "noise_model", "integrator": "integrator"}


@dataclass(frozen=True)
class Component:
    """One registered component: its kind and name, the function or object (or, for a
    built-in, ``"module:attribute"`` that names it), its own parameters (name → a
    :class:`~jaxsim.model.params.Spec` or the keyword arguments of one), what the rest of
    jaxsim reads of it without calling it (``meta``), and the module that registered it."""

    kind: str
    name: str
    target: Any
    doc: str = ""
    params: Mapping[str, Any] = field(default_factory=dict)
    meta: Mapping[str, Any] = field(default_factory=dict)
    module: str = ""

    def load(self) -> Any:
        """The component itself (a built-in's module is imported on first use)."""
        if isinstance(self.target, str):
            module, _, attr = self.target.partition(":")
            return getattr(importlib.import_module(module), attr)
        return self.target


class Registry(Mapping):
    """A read-only mapping name → component of one kind (``jaxsim.components(kind)``), in
    the order of registration. :meth:`entry` gives the :class:`Component` record."""

    def __init__(self, kind: str):
        self.kind = kind
        self._entries: dict[str, Component] = {}

    def __getitem__(self, name: str) -> Any:
        return self.entry(name).load()

    def __contains__(self, name) -> bool:  # without loading it
        return name in self._entries

    def __iter__(self) -> Iterator[str]:
        return iter(self._entries)

    def __len__(self) -> int:
        return len(self._entries)

    def __repr__(self) -> str:
        return f"<jaxsim {self.kind} components: {', '.join(self._entries)}>"

    def entry(self, name: str) -> Component:
        try:
            return self._entries[name]
        except KeyError:
            raise JaxsimError(f"{self.kind}={name!r} is not a registered {self.kind}; "
                              f"registered: {', '.join(self._entries)} (a study's "
                              f"`components` key imports modules that register more)") from None

    def names(self) -> tuple[str, ...]:
        return tuple(self._entries)


_TABLES = {kind: Registry(kind) for kind in KINDS}
# called with each new Component after it is in its table (params.py adds its parameters and
# choices); one that raises undoes the registration
_LISTENERS: list[Callable[[Component], None]] = []


def components(kind: str) -> Registry:
    """The read-only table of one kind: name → component."""
    try:
        return _TABLES[kind]
    except KeyError:
        raise JaxsimError(f"components: kind={kind!r} is unknown; allowed: "
                          f"{', '.join(KINDS)}") from None


_NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_\-]*\Z")


def add(kind: str, name: str, target: Any, *, doc: str = "",
        params: Mapping[str, Any] | None = None, module: str = "", **meta) -> Component:
    """Put a component into its table (what :func:`register` and :func:`_builtins` call)."""
    table = components(kind)
    if not isinstance(name, str) or not _NAME.match(name):
        raise JaxsimError(f"register: name={name!r} is not allowed; a component's name is "
                          f"letters, digits, '_' and '-', not starting with a digit")
    old = table._entries.get(name)
    c = Component(kind, name, target, doc, dict(params or {}), dict(meta), module)
    if old is not None and old.module != c.module:
        raise JaxsimError(f"register: {kind}={name!r} is already registered (by "
                          f"{old.module or 'jaxsim'}); choose another name")
    table._entries[name] = c
    try:
        for listener in _LISTENERS:
            listener(c)
    except BaseException:
        if old is None:
            del table._entries[name]
        else:
            table._entries[name] = old
        raise
    return c


def register(kind: str, name: str, *, params: Mapping[str, Any] | None = None,
             doc: str = "", **meta) -> Callable[[Any], Any]:
    """A decorator (``jaxsim.register``): the decorated function or object becomes the
    component ``name`` of ``kind``; ``params`` declares its own parameters (name → a
    :class:`~jaxsim.model.params.Spec`, or a dict of Spec's keyword arguments: default,
    unit, doc, lo, hi, …), which then appear in ``jaxsim params``, are checked and sweepable,
    and reach the component as ``p.extra[name]``. Returns the decorated object unchanged."""
    def decorate(target):
        module = getattr(target, "__module__", None) or "__main__"
        add(kind, name, target, doc=doc or (getattr(target, "__doc__", None) or "").strip()
            .split("\n")[0], params=params, module=module, **meta)
        return target

    return decorate


def listen(listener: Callable[[Component], None]) -> None:
    """Call ``listener`` for every component registered so far and from now on."""
    _LISTENERS.append(listener)
    for table in _TABLES.values():
        for c in list(table._entries.values()):
            listener(c)


# --- modules that a study names (`components = ["module.path", ...]`) ---------------------

def check_module_name(name: Any, where: str) -> str:
    """A module to import by name: a dotted Python name of an installed module, never a
    path (a study file someone sent would otherwise pick the code it runs)."""
    if (not isinstance(name, str) or "/" in name or "\\" in name or name.endswith(".py")
            or not all(part.isidentifier() for part in name.split("."))):
        raise JaxsimError(f"{where}: components entry {name!r} is not allowed; give the dotted "
                          f"name of an installed module (e.g. 'mypkg.controllers'), not a "
                          f"path or a file name")
    return name


def import_modules(names, where: str = "components") -> None:
    """Import each module of ``names`` (dotted names, :func:`check_module_name`), so that
    what they register is in the tables: in the parent before a study's parameters are
    resolved, and in every worker process and on every Dask worker before a block is traced
    (:func:`jaxsim.engine.blocks.compiled`)."""
    for name in names:
        check_module_name(name, where)
        if name in sys.modules:
            continue
        try:
            importlib.import_module(name)
        except ImportError as e:
            raise JaxsimError(f"{where}: components entry {name!r} cannot be imported ({e}); "
                              f"install the module or put its directory on PYTHONPATH") from None


def module_version(module: str) -> str:
    """A module's ``__version__``, else its distribution's version, else "unknown"."""
    from importlib import metadata

    top = module.split(".")[0]
    for name in (module, top):
        m = sys.modules.get(name)
        v = getattr(m, "__version__", None)
        if isinstance(v, str):
            return v
    try:
        for dist in metadata.packages_distributions().get(top, []):
            return metadata.version(dist)
    except Exception:  # noqa: BLE001 (broken metadata of some other package)
        pass
    return "unknown"


def used(values: Mapping[str, Any], axes: Mapping[str, Any] = {}) -> list[dict[str, str]]:
    """The components that a run with these parameters (fixed ``values``, swept ``axes``)
    is made of, each with the module that provides it and its version: what every result
    file records (attribute ``components``, JSON) and ``jaxsim info`` shows."""
    from ..version import __version__

    out = []
    for kind, param in PARAMETER.items():
        names = axes[param] if param in axes else [values.get(param)]
        for name in names:
            name = name.decode() if isinstance(name, bytes) else name
            c = _TABLES[kind]._entries.get(str(name))
            if c is None:
                continue
            module = c.module or "jaxsim"
            version = __version__ if module.split(".")[0] == "jaxsim" else module_version(module)
            out.append({"kind": kind, "name": c.name, "module": module, "version": version})
    return out


# --- the built-in components ----------------------------------------------------------------

def _builtins() -> None:
    """The components of the paper's loop and of jaxsim's additions: one line each."""
    m = "jaxsim.model."
    add("controller", "flatness", m + "controller:component",
        doc="the paper's flatness-based dynamic feedback linearisation (18), (19)")
    # the delay estimator's forms: states = their integrated states; window = σ compares
    # heading changes (no Heun second stage of σ); gain = G's default; reads_true_w = the
    # oracle's w(t − τ), which the robot does not have (docs/estimator.md)
    forms = m + "estimator_forms:"
    add("estimator", "oracle", forms + "ORACLE", states=(), window=False, gain=2e-2,
        reads_true_w=True, doc="σ = w(t − τ) − w(t − τ̂) with the true delayed w")
    add("estimator", "differentiator", forms + "DIFFERENTIATOR", states=("d0", "d1"),
        window=False, gain=2e-2, reads_true_w=False,
        doc="the same σ with a super-twisting differentiator of the noisy z_θ (Remark 3)")
    add("estimator", "increments", forms + "INCREMENTS", states=("theta_int",), window=True,
        gain=0.1, reads_true_w=False, window_lines=True,
        doc="measured heading change over increment_window against the commanded one")
    add("estimator", "washout", forms + "WASHOUT", states=("z_low", "theta_washed"),
        window=True, gain=0.1, reads_true_w=False,
        doc="z_θ and Θ = ∫w through the same high-pass (washout_time)")
    add("trajectory", "bezier", m + "paths:bezier", doc="the default closed B-spline loop")
    add("trajectory", "eight", m + "paths:eight", doc="a figure eight (eight_A, eight_omega)")
    add("trajectory", "circle", m + "paths:circle", doc="a circle (circle_R, circle_omega)")
    add("noise", "clipped_normal", m + "noise:clipped_normal",
        doc="N(0, noise_std²) clipped to ±noise_bound (7)")
    # stages: evaluations of the right-hand side a step (a one-stage scheme's differentiator
    # estimate already includes the sample at t_k)
    add("integrator", "euler", m + "integrators:euler", stages=1,
        doc="forward Euler (first order)")
    add("integrator", "heun", m + "integrators:heun", stages=2,
        doc="Heun's explicit trapezoidal rule (second order, two evaluations a step)")
    # the maps of a sweep: f(outcome) over a cell's trials (trials on the last axis), in the
    # order of the file's datasets; units of the map, the axis label of its plot, the
    # per-trial outcome it is a statistic of (a time: plotted on a log scale, log=True)
    maps = m + "maps:"
    add("metric", "stable_fraction", maps + "stable_fraction", units="1",
        doc="stable fraction of the cell's trials", label="stable fraction")
    add("metric", "diverged_fraction", maps + "diverged_fraction", units="1",
        doc="diverged fraction of the cell's trials", label="diverged fraction")
    add("metric", "t_conv_median", maps + "t_conv_median", units="s",
        doc="median convergence time t_conv", label="median convergence time t_conv [s]",
        source="t_conv", log=True)
    add("metric", "t_conv_p90", maps + "t_conv_p90", units="s", doc="90th percentile of t_conv",
        label="90th percentile of t_conv [s]", source="t_conv", log=True)
    add("metric", "t_tau_median", maps + "t_tau_median", units="s",
        doc="median settling time of the delay estimate t_tau",
        label="median delay-estimate settling time t_tau [s]", source="t_tau", log=True)


_builtins()
