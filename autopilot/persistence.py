"""The core's side of the persistent state (docs/storage.md): every change
written before it is acknowledged, the stored state taken at start, and
MAV_CMD_PREFLIGHT_STORAGE / MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN as PX4's
commander answers them.  The files themselves are :mod:`autopilot.storage`'s.
"""
from __future__ import annotations

from uuv_core.config import Section
from uuv_core.mavlink.link import mavlink

from .configuration import AutopilotConfig
from .parameters import ParameterServer
from .storage import StateStore, StoredState


class Persistence:
    """Between an :class:`~autopilot.core.AutopilotCore` and its
    :class:`~autopilot.storage.StateStore` (None: nothing is kept).

    Made first, from the configuration (the file with --set), the store and
    what it held at start (``stored``): :attr:`config` is the configuration
    with the stored parameter values over the file's, except the config keys
    in ``pinned`` (given with --set, which wins); :attr:`defaults` stays the
    one the parameters' defaults come from.  :meth:`attach` then gives the
    core's parameter server its stored values and wraps its ``on_set`` and
    the mission server's ``on_upload`` so that each change is on disk before
    it is acknowledged (a failed write refuses the change: ValueError, which
    both servers answer as a refusal)."""

    def __init__(self, config: AutopilotConfig, store: StateStore | None = None, stored: StoredState | None = None,
                 pinned: frozenset[str] = frozenset()):
        self.store = store
        self.stored = stored if stored is not None else StoredState()
        self._pinned = frozenset(pinned)
        #: the configuration the parameters' defaults come from (the file with --set)
        self.defaults = config
        self.config, self._applied, self._notes = stored_config(config, self.stored.parameters, self._pinned)
        #: set by MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN: the program builds a fresh core after sending the ACK
        self.reboot_requested = False
        self.params = self.navigator = self.state = self.outbox = None

    def attach(self, core) -> None:
        """The core's servers with the stored state, their writes and the commands."""
        self.params, self.navigator, self.state, self.outbox = core.params, core.navigator, core.state, core.outbox
        on_set = core._param_set  # the configuration rebuilt from the new value
        for name, value in self._applied.items():  # checked by stored_config: the same table, the same checks
            self.params.set(name, value)
        self.outbox.drain()  # no PARAM_VALUE broadcast for the start-up values

        def stored_then(name, value):  # written first: the PARAM_VALUE after it acknowledges a stored change
            self.save_parameters()
            on_set(name, value)

        self.params.on_set = stored_then
        missions = self.navigator.missions
        missions.on_upload = self._stored_upload(missions.on_upload)
        if getattr(missions, "on_fence", None) is not None:  # a mission server that keeps a fence
            missions.on_fence = self._stored_fence(missions.on_fence)
        core.commands.on_command = self.command
        for severity, line in self._notes:
            self.outbox.status(severity, line)
        self.load_lists(self.stored)

    def _stored_upload(self, on_upload):
        """``on_upload`` with the mission written before the MISSION_ACK: a
        mission the navigator can fly (or none) is stored, then judged; one it
        refuses is refused as before and not written."""
        def upload(items):
            if items:
                try:
                    self.navigator.plan(items)
                except ValueError:
                    return on_upload(items)  # refused with its reason, nothing written
            old = list(self.navigator.missions.items)
            self.save_list("mission", items)  # ValueError: MAV_MISSION_ERROR with the reason
            verdict = on_upload(items)
            result = verdict[0] if isinstance(verdict, tuple) else verdict
            if result not in (None, mavlink.MAV_MISSION_ACCEPTED):
                self.save_list("mission", old)
            return verdict
        return upload

    def changed_parameters(self) -> dict[str, float | int]:
        """The parameters that differ from their defaults (what is stored)."""
        return {d.name: self.params[d.name] for d in self.params.definitions
                if not d.read_only and self.params[d.name] != d.coerce(d.default)}

    def _stored_fence(self, on_fence):
        """``on_fence`` with the fence written before the MISSION_ACK: judged
        (and taken) first, then written; a write that fails puts the old
        fence back and refuses the new one."""
        def upload(items):
            old = list(self.navigator.missions.fence)
            verdict = on_fence(items)
            result = verdict[0] if isinstance(verdict, tuple) else verdict
            if result in (None, mavlink.MAV_MISSION_ACCEPTED):
                try:
                    self.save_list("fence", items)
                except ValueError:
                    on_fence(old)
                    raise
            return verdict
        return upload

    def save_parameters(self) -> None:
        if self.store is None:
            return
        try:
            self.store.save_parameters(self.changed_parameters())
        except OSError as exc:
            raise ValueError(f"not stored ({exc.strerror or exc})") from None

    def save_list(self, name: str, items) -> None:
        """Write one list of the mission server (ValueError with the reason if it failed)."""
        if self.store is None:
            return
        try:
            self.store.save_list(name, items)
        except OSError as exc:
            raise ValueError(f"{name} not stored: {exc.strerror or exc}") from None

    def load_lists(self, stored: StoredState) -> None:
        """The stored mission, planned as an upload is (one that cannot be
        flown any more, e.g. with another origin, is dropped with a warning)."""
        missions = self.navigator.missions
        fence = stored.lists.get("fence", [])
        if fence and getattr(missions, "on_fence", None) is not None:  # first: the mission is checked against it
            verdict = self.navigator.upload_fence(fence)
            if verdict[0] == mavlink.MAV_MISSION_ACCEPTED:
                missions.fence = tuple(fence)
            else:
                self.outbox.status(mavlink.MAV_SEVERITY_WARNING, f"stored fence not loaded: {verdict[1]}"[:50])
                self.outbox.note(f"stored fence not loaded: {verdict[1]}")
            fence = []
        items = stored.lists.get("mission", [])
        if items:
            try:
                steps = self.navigator.plan(items)
                self.navigator.missions.set_items(items)
            except ValueError as exc:
                self.outbox.status(mavlink.MAV_SEVERITY_WARNING, f"stored mission not loaded: {exc}")
            else:
                self.navigator.store(items, steps)
                self.outbox.note(f"mission of {len(items)} items loaded from {self.store.missions_path}"
                                 if self.store is not None else f"mission of {len(items)} items loaded")
        for name, left in (("fence", fence), ("rally", stored.lists.get("rally"))):
            if left:
                self.outbox.status(mavlink.MAV_SEVERITY_WARNING, f"stored {name} not loaded: not supported")

    def command(self, command: int, p: list) -> tuple[int, str] | None:
        """MAV_CMD_PREFLIGHT_STORAGE and MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN as
        PX4's commander answers them (refused while armed); None for any other command."""
        if command not in (mavlink.MAV_CMD_PREFLIGHT_STORAGE, mavlink.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN):
            return None
        t_rejected = mavlink.MAV_RESULT_TEMPORARILY_REJECTED
        if command == mavlink.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN:
            # param1 (autopilot): 0 nothing, 1 reboot, 2 shutdown, 3 reboot to bootloader
            if p[0] != 1:
                return (mavlink.MAV_RESULT_ACCEPTED, "") if p[0] == 0 else (
                    mavlink.MAV_RESULT_UNSUPPORTED, "reboot: only param1 = 1 (reboot) is supported")
            if self.state.armed:
                return t_rejected, "reboot refused: armed"
            self.reboot_requested = True
            return mavlink.MAV_RESULT_ACCEPTED, "rebooting: the core restarts from its stored state"
        # param1 (parameters): 0 read from storage, 1 write to storage, 2 reset to defaults
        if p[0] not in (0, 1, 2):
            return mavlink.MAV_RESULT_DENIED, "storage: param1 must be 0 (read), 1 (write) or 2 (reset)"
        if self.state.armed:
            return t_rejected, "storage refused: armed"
        if self.store is None and p[0] != 2:
            return mavlink.MAV_RESULT_FAILED, "storage: off (--state-dir none)"
        try:
            if p[0] == 0:
                stored = self.store.load().parameters
                target = {d.name: d.default if pinned_key(d.key, self._pinned) else stored.get(d.name, d.default)
                          for d in self.params.definitions if not d.read_only}
            elif p[0] == 1:
                self.save_parameters()
                return mavlink.MAV_RESULT_ACCEPTED, "parameters stored"
            else:
                target = {d.name: d.default for d in self.params.definitions if not d.read_only}
        except ValueError as exc:  # StorageError, or a write that failed
            return mavlink.MAV_RESULT_FAILED, str(exc)
        refused = [name for name, value in target.items() if self.params.set(name, value) is not None]
        if p[0] == 2:
            self.save_parameters()  # nothing differs any more (also when no set above changed anything)
        if refused:
            return mavlink.MAV_RESULT_FAILED, f"storage: {len(refused)} refused: {', '.join(refused)}"
        return mavlink.MAV_RESULT_ACCEPTED, "parameters read" if p[0] == 0 else "parameters reset to defaults"


def pinned_key(key: str | None, pinned: frozenset[str]) -> bool:
    """Whether a parameter's config key (``fuzzy.v_m[0]``) was given with --set (``fuzzy.v_m``)."""
    return key is not None and (key in pinned or key.split("[", 1)[0] in pinned)


def stored_config(config: AutopilotConfig, stored: dict, pinned: frozenset[str] = frozenset()
                  ) -> tuple[AutopilotConfig, dict, list[tuple[int, str]]]:
    """The configuration with the stored parameter values over the config
    file's, but not over a config key given with ``--set`` (``pinned``):
    (config, the stored values taken, the start-up notes as (severity, line)).
    A stored value that is no longer a parameter or no longer valid is left
    out with a warning."""
    if not stored:
        return config, {}, []
    probe = ParameterServer.for_autopilot(config.section.to_dict(), lambda msg: None,
                                          config_path=config.section.path)
    applied, notes = {}, []
    for name, value in stored.items():
        if name not in probe:
            notes.append((mavlink.MAV_SEVERITY_WARNING, f"stored {name} ignored: no such parameter"))
            continue
        d = probe.definition(name)
        if pinned_key(d.key, pinned):
            notes.append((mavlink.MAV_SEVERITY_NOTICE, f"stored {name}={value:g} ignored: --set {d.key}"))
            continue
        before = probe[name]
        reason = probe.set(name, value)
        if reason is not None:
            notes.append((mavlink.MAV_SEVERITY_WARNING, f"stored {name} ignored: {reason}"))
            continue
        applied[name] = probe[name]
        if probe[name] != before:
            notes.append((mavlink.MAV_SEVERITY_NOTICE, f"stored {name}={probe[name]:g} over file's {before:g}"))
    section = config.section
    return (AutopilotConfig.from_section(Section(probe.config(), section.source, "", section.path)), applied,
            notes)


__all__ = ["Persistence", "pinned_key", "stored_config"]
