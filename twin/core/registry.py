"""The one registry of named extensions: scan patterns (:mod:`twin.scan.registry`) and samples
(:mod:`twin.model.samples`) are each a :class:`Registry` of entries under lower-case names.

A registry holds the entries registered in code (the built-in ones, those of a module that
``--plugin MODULE`` imports) and, looked up on first need, those that installed packages
publish as entry points of its group (``afm_twin.patterns``, ``afm_twin.samples``). An entry
is any object with a ``factory`` attribute (what builds the pattern or the sample); what an
entry holds beyond it, and how it is checked, is the registering module's business.
"""

from __future__ import annotations

import inspect
from typing import Callable, Generic, TypeVar

from twin.core.errors import ConfigError, require, suggestion

#: the type of a registry's entries
Entry = TypeVar("Entry")


def check_name(kind: str, name) -> str:
    """``name`` if it is a lower-case identifier (letters, digits, ``_``, ``-``), else :class:`ConfigError`.

    Parameters
    ----------
    kind : str
        What is named, for the message (``"scan pattern"``, ``"sample"``).
    name : str
        The name to register.

    Returns
    -------
    str
        ``name``.
    """
    require(
        isinstance(name, str)
        and bool(name)
        and name.replace("_", "").replace("-", "").isalnum()
        and name == name.lower(),
        f"{kind} name must be a lower-case identifier, got {name!r}",
    )
    return name


def entry_point_objects(group: str, kind: str, skip=()):
    """Load the objects of the installed packages' entry points of ``group``; yields ``(ep, obj)``.

    An entry point that fails to load names itself in a :class:`ConfigError` instead of breaking the twin.

    Parameters
    ----------
    group : str
        The entry-point group, e.g. ``"afm_twin.patterns"``.
    kind : str
        What the group holds, for the message (``"scan pattern"``, ``"sample"``).
    skip : container of str
        Names already registered (not loaded again).

    Yields
    ------
    (importlib.metadata.EntryPoint, object)
        The entry point and the object it names.
    """
    import importlib.metadata

    for ep in importlib.metadata.entry_points(group=group):
        if ep.name in skip:
            continue
        try:
            obj = ep.load()
        except Exception as exc:  # a broken entry point names itself, it does not break the twin
            raise ConfigError(
                f"{kind} {ep.name!r} from entry point {ep.value!r} could not be loaded: {type(exc).__name__}: {exc}"
            ) from None
        yield ep, obj


def first_doc_line(obj) -> str:
    """The first line of ``obj``'s docstring ('' without one).

    Parameters
    ----------
    obj : object
        A function or class.

    Returns
    -------
    str
    """
    doc = (inspect.getdoc(obj) or "").strip().splitlines()
    return doc[0] if doc else ""


class Registry(Generic[Entry]):
    """Entries by name, of one kind, with the entry points of ``entry_point_group`` loaded on first need.

    Parameters
    ----------
    kind : str
        What the entries are, for the messages (``"scan pattern"``, ``"sample"``).
    entry_point_group : str
        The entry-point group searched for the entries of installed packages.
    register_entry_point : callable
        ``(ep, obj) -> None``: registers the object ``obj`` of the entry point ``ep`` (the
        registering module's own ``register_*``, with its checks).
    how_to_add : str
        How a user adds an entry, for the unknown-name message, e.g. ``"twin.scan.register_pattern"``.

    Attributes
    ----------
    builtin : frozenset of str
        Names that :meth:`unregister` refuses to remove (:meth:`mark_builtin`).
    entry_points_loaded : bool
        Whether the entry points have been looked up (set it to False to look them up again).
    """

    def __init__(
        self, kind: str, entry_point_group: str, register_entry_point: Callable[..., None], how_to_add: str
    ) -> None:
        self.kind = kind
        self.entry_point_group = entry_point_group
        self.register_entry_point = register_entry_point
        self.how_to_add = how_to_add
        self.builtin: frozenset[str] = frozenset()
        self.entry_points_loaded = False
        self._entries: dict[str, Entry] = {}

    def register(self, name: str, entry: Entry, *, replace: bool = False) -> Entry:
        """Register ``entry`` under ``name``; the same factory registered again replaces its entry.

        Parameters
        ----------
        name : str
            Lower-case identifier (letters, digits, ``_``, ``-``).
        entry : object
            The entry, with a ``factory`` attribute.
        replace : bool
            Allow replacing an entry of another factory under the same name.

        Returns
        -------
        object
            ``entry``.
        """
        self.check_free(name, entry.factory, replace=replace)
        self._entries[name] = entry
        return entry

    def check_free(self, name: str, factory, *, replace: bool = False) -> None:
        """Raise :class:`ConfigError` unless ``name`` is a valid name that ``factory`` may take.

        Parameters
        ----------
        name : str
            The name to register.
        factory : callable
            What the entry would build; the same factory may take its name again.
        replace : bool
            Allow replacing an entry of another factory.
        """
        check_name(self.kind, name)
        require(
            name not in self._entries or replace or self._entries[name].factory is factory,
            f"a {self.kind} {name!r} is already registered (pass replace=True to replace it)",
        )

    def unregister(self, name: str) -> None:
        """Remove the entry ``name`` (not a built-in one; an unknown name is ignored).

        Parameters
        ----------
        name : str
            The registered name.
        """
        require(name not in self.builtin, f"the built-in {self.kind} {name!r} cannot be unregistered")
        self._entries.pop(name, None)

    def mark_builtin(self, names) -> None:
        """Make the registered ``names`` built-in: :meth:`unregister` refuses them.

        Parameters
        ----------
        names : iterable of str
            Registered names.
        """
        self.builtin = self.builtin | frozenset(names)

    def load_entry_points(self) -> None:
        """Register the entry points of the group, once (names already registered are skipped)."""
        if self.entry_points_loaded:
            return
        self.entry_points_loaded = True
        for ep, obj in entry_point_objects(self.entry_point_group, self.kind, skip=self._entries):
            self.register_entry_point(ep, obj)

    def get(self, name: str) -> Entry:
        """The entry ``name`` (entry points are looked up when it is not registered).

        Parameters
        ----------
        name : str
            A registered name (:meth:`names`).

        Returns
        -------
        object
            The entry.

        Raises
        ------
        ConfigError
            ``unknown KIND 'NAME'; registered: A, B`` with the closest name and how to add one.
        """
        if name not in self._entries:
            self.load_entry_points()
        try:
            return self._entries[name]
        except KeyError:
            names = self.names()
            raise ConfigError(
                f"unknown {self.kind} {name!r}; registered: {', '.join(names)}{suggestion(str(name), names)} "
                f"(add one with {self.how_to_add} in a module given to --plugin)"
            ) from None

    def names(self) -> list[str]:
        """Names of all entries (registered in code, and the entry points'), sorted.

        Returns
        -------
        list of str
        """
        self.load_entry_points()
        return sorted(self._entries)

    def entries(self) -> list[Entry]:
        """All entries (registered in code, and the entry points'), in registration order.

        Returns
        -------
        list
        """
        self.load_entry_points()
        return list(self._entries.values())

    def registered(self) -> list[Entry]:
        """The entries registered so far, without looking up the entry points (for checks while registering).

        Returns
        -------
        list
        """
        return list(self._entries.values())
