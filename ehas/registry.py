"""Open registries: controllers and scenarios by name, or by a ``module:callable`` reference.

A study names its controllers and scenarios.  A name is either

* a **registered name**: the built-ins (``passive``, ``skyhook``, ``lqr``, ``rmpc``,
  ``rmpc-nominal``, ``qp-mpc``, ``qp-mpc-preview``; ``bump``, ``iso-A`` … ``iso-H``),
  registered by this module from :mod:`ehas.builtins`, or one registered from Python with
  :func:`register_controller` / :func:`register_scenario`; or
* a **reference** ``package.module:callable`` (``callable`` may be dotted,
  ``module:Class.method``): the module is imported and the callable used as the builder.
  A TOML file and the command line can name a user's design this way, with no Python
  registration step; the module must be importable (on ``sys.path``).

Either may carry the CLI sugar ``@ideal`` (ideal force actuators instead of the EH ones),
e.g. ``lqr@ideal`` or ``mypkg.designs:build@ideal``.

Builders (see :mod:`ehas.builtins` for the signatures):

* a controller builder ``builder(config, plant)`` returns a controller (checked by
  :func:`ehas.studies.build_controller`);
* a scenario builder ``builder(params, speed_kmh=, duration=, seed=, dt=)`` returns a
  :class:`~ehas.models.road.RoadProfile` (checked by :func:`build_road`).

A bad reference (no ``:``, a module that does not import, a missing attribute, not callable,
a builder that returns the wrong thing) raises :class:`~ehas.errors.ParameterError` naming
the field and the reference.

The registries live for the process (registration from Python is not seen by the worker
processes of :func:`ehas.studies.compare`; those runs stay in-process).
"""

from __future__ import annotations

import importlib
import re
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from ehas.builtins import BUILTIN_CONTROLLERS, BUILTIN_SCENARIOS
from ehas.errors import EhasError, ParameterError
from ehas.models.params import SuspensionParams
from ehas.models.road import RoadProfile

__all__ = ["Registry", "ControllerName", "CONTROLLERS", "SCENARIOS", "register_controller",
           "register_scenario", "controller_names", "scenario_names", "parse_controller",
           "controller_builder", "scenario_builder", "check_scenario", "build_road",
           "is_reference", "resolve_reference", "is_builtin", "call_user_builder"]

_NAME = re.compile(r"^[A-Za-z0-9_][A-Za-z0-9_.\-]*$")
_REFERENCE = re.compile(r"^[A-Za-z_][\w.]*:[A-Za-z_][\w.]*$")


def is_reference(text: str) -> bool:
    """True when ``text`` has the form ``package.module:callable``."""
    return isinstance(text, str) and bool(_REFERENCE.match(text))


def resolve_reference(reference: str, *, field: str) -> Callable[..., Any]:
    """Import ``package.module:callable`` and return the callable.

    Raises
    ------
    ParameterError
        Naming ``field`` and ``reference`` when the form is wrong, the module does not
        import, the attribute is missing or it is not callable.
    """
    if not is_reference(reference):
        raise ParameterError(f"{field} = {reference!r}: not a reference; allowed: "
                             "'package.module:callable'")
    module_name, _, attr_path = reference.partition(":")
    try:
        target: Any = importlib.import_module(module_name)
    except ImportError as exc:
        raise ParameterError(f"{field} = {reference!r}: cannot import module "
                             f"{module_name!r} ({exc}); the module must be on sys.path") from exc
    except Exception as exc:  # a user module that fails while importing
        raise ParameterError(f"{field} = {reference!r}: importing {module_name!r} raised "
                             f"{type(exc).__name__}: {exc}") from exc
    for part in attr_path.split("."):
        try:
            target = getattr(target, part)
        except AttributeError as exc:
            raise ParameterError(f"{field} = {reference!r}: {module_name!r} has no attribute "
                                 f"{attr_path!r}") from exc
    if not callable(target):
        raise ParameterError(f"{field} = {reference!r}: {attr_path!r} is a "
                             f"{type(target).__name__}, not callable; allowed: a builder "
                             "function or class")
    return target


class Registry:
    """Builders by name, of one kind (``"controller"`` or ``"scenario"``)."""

    def __init__(self, kind: str) -> None:
        self.kind = kind
        self._builders: dict[str, Callable[..., Any]] = {}
        self._builtin: set[str] = set()

    def register(self, name: str, builder: Callable[..., Any], *, replace: bool = False,
                 builtin: bool = False) -> None:
        """Register ``builder`` under ``name``.

        Raises ParameterError for a malformed name, a non-callable builder, or a name that
        is taken (unless ``replace``; a built-in name can never be replaced).
        """
        if not isinstance(name, str) or not _NAME.match(name):
            raise ParameterError(f"{self.kind} name {name!r}: allowed: letters, digits, "
                                 "'_', '-', '.' (no ':', '@', ',' or spaces)")
        if not callable(builder):
            raise ParameterError(f"{self.kind} {name!r}: builder {builder!r} is not callable")
        if name in self._builtin:
            raise ParameterError(f"{self.kind} {name!r} is built in and cannot be replaced; "
                                 "register yours under another name")
        if name in self._builders and not replace:
            raise ParameterError(f"{self.kind} {name!r} is already registered; pass "
                                 "replace=True to replace it")
        self._builders[name] = builder
        if builtin:
            self._builtin.add(name)

    def unregister(self, name: str) -> None:
        """Remove a user registration (built-ins stay)."""
        if name in self._builtin:
            raise ParameterError(f"{self.kind} {name!r} is built in and cannot be removed")
        self._builders.pop(name, None)

    def names(self) -> tuple[str, ...]:
        """Every registered name, built-ins first."""
        return tuple(self._builders)

    def is_builtin(self, name: str) -> bool:
        """True for a built-in name."""
        return name in self._builtin

    def builder(self, name: str, *, field: str) -> Callable[..., Any]:
        """The builder of a registered name or of a ``module:callable`` reference."""
        if isinstance(name, str) and name in self._builders:
            return self._builders[name]
        if isinstance(name, str) and ":" in name:
            return resolve_reference(name, field=field)
        raise ParameterError(f"{field} = {name!r}: unknown {self.kind}; allowed: "
                             f"{', '.join(self._builders)}, or a 'package.module:callable' "
                             "reference")


CONTROLLERS = Registry("controller")
"""The controller builders of this process."""
SCENARIOS = Registry("scenario")
"""The scenario builders of this process."""
for _name, _builder in BUILTIN_CONTROLLERS.items():
    CONTROLLERS.register(_name, _builder, builtin=True)
for _name, _builder in BUILTIN_SCENARIOS.items():
    SCENARIOS.register(_name, _builder, builtin=True)


def register_controller(name: str, builder: Callable[..., Any], *,
                        replace: bool = False) -> None:
    """Register a controller builder ``builder(config, plant) -> controller`` by name.

    Afterwards ``name`` (and ``name@ideal``) can be used wherever a built-in controller name
    can: :func:`ehas.studies.compare`, :func:`~ehas.studies.run_one`, a
    :class:`~ehas.config.StudyConfig`, and :func:`ehas.checks.run_checks` via
    ``controller=``.
    """
    CONTROLLERS.register(name, builder, replace=replace)


def register_scenario(name: str, builder: Callable[..., RoadProfile], *,
                      replace: bool = False) -> None:
    """Register a scenario builder ``builder(params, *, speed_kmh, duration, seed, dt)``."""
    SCENARIOS.register(name, builder, replace=replace)


def controller_names() -> tuple[str, ...]:
    """Registered controller names (built-ins first)."""
    return CONTROLLERS.names()


def scenario_names() -> tuple[str, ...]:
    """Registered scenario names (built-ins first)."""
    return SCENARIOS.names()


def is_builtin(name: str) -> bool:
    """True when ``name`` (without ``@ideal``) is a built-in controller."""
    return CONTROLLERS.is_builtin(name.partition("@")[0] if isinstance(name, str) else name)


@dataclass(frozen=True)
class ControllerName:
    """A parsed controller name: ``base`` (registered name or reference) and the actuators."""

    base: str
    """The registered name or the ``module:callable`` reference."""
    ideal: bool
    """Ideal force actuators (``@ideal``; always for ``passive``)."""
    builder: Callable[..., Any]
    """The builder of ``base``."""


def parse_controller(name: str, *, field: str = "controller") -> ControllerName:
    """Parse ``"lqr@ideal"`` or ``"pkg.mod:build"``; unknown names raise ParameterError."""
    if not isinstance(name, str):
        raise ParameterError(f"{field} = {name!r}: allowed: a controller name (a string)")
    base, at, suffix = name.rpartition("@") if "@" in name else (name, "", "")
    if at and suffix != "ideal":
        raise ParameterError(f"{field} = {name!r}: unknown suffix '@{suffix}'; allowed: "
                             "'@ideal' (ideal force actuators) or none")
    builder = CONTROLLERS.builder(base, field=field)
    return ControllerName(base, bool(at) or base == "passive", builder)


def controller_builder(name: str, *, field: str = "controller") -> Callable[..., Any]:
    """The builder of a controller name (without ``@ideal``) or reference."""
    return CONTROLLERS.builder(name, field=field)


def scenario_builder(name: str, *, field: str = "scenario") -> Callable[..., RoadProfile]:
    """The builder of a scenario name or reference."""
    return SCENARIOS.builder(name, field=field)


def call_user_builder(name: str, field: str, builder: Callable[..., Any], *args: Any,
                      **kwargs: Any) -> Any:
    """``builder(*args, **kwargs)``; when ``name`` is a ``package.module:callable``
    reference, an exception of the user's code (other than an :class:`~ehas.errors.EhasError`)
    becomes a ParameterError naming ``field``, the reference and the exception (a built-in
    builder's exception is a bug of ehas and propagates)."""
    if not is_reference(name.rpartition("@")[0] if "@" in name else name):
        return builder(*args, **kwargs)
    try:
        return builder(*args, **kwargs)
    except EhasError:
        raise
    except Exception as exc:
        raise ParameterError(f"{field} = {name!r}: its builder raised {type(exc).__name__}: "
                             f"{exc}") from exc


def check_scenario(name: str, *, field: str = "scenario") -> None:
    """Raise ParameterError unless ``name`` is a registered scenario or a reference."""
    scenario_builder(name, field=field)


def build_road(name: str, params: SuspensionParams, *, speed_kmh: float, duration: float,
               seed: int = 0, dt: float = 1e-4, field: str = "scenario") -> RoadProfile:
    """The road of scenario ``name`` at the four wheels, checked to be a RoadProfile."""
    builder = scenario_builder(name, field=field)
    road = call_user_builder(name, field, builder, params, speed_kmh=speed_kmh,
                             duration=duration, seed=seed, dt=dt)
    if not isinstance(road, RoadProfile):
        raise ParameterError(f"{field} = {name!r}: its builder returned a "
                             f"{type(road).__name__}; allowed: a RoadProfile "
                             "(ehas.models.road)")
    return road
