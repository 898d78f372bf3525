"""The SUMO process of a plant: its command line, start, liveness, and closing after an error.

:class:`SumoSession` is the part of :class:`models.sumo.SumoPlant` that owns the simulation (a
mixin: the plant holds ``mode``, ``network``, ``dt``, ``step_length``, ``time_to_teleport``,
``gui``, ``sumo_args``, the run's seed ``_seed`` and ``sim_seed_offset``, folder ``_run_dir`` and count ``_run_count``, and
the time ``_t``). libsumo runs one simulation per process: the plant whose libsumo run is open is
recorded here, a second plant's start is refused while it runs, and that run is closed at exit
before its temporary folder is removed.
"""
from __future__ import annotations

import logging
import weakref
from pathlib import Path

from models.base import PlantError
from models.networks import check_sumo_versions
from models.sumo_run import register_exit_hook, run_command

__all__ = ["SumoSession"]

logger = logging.getLogger("models.sumo")


_LIBSUMO_OWNER = None  # weakref to the SumoPlant whose libsumo run is open (one per process)


def _libsumo_owner() -> "SumoPlant | None":
    """The SumoPlant whose libsumo run is open, or None."""
    owner = _LIBSUMO_OWNER() if _LIBSUMO_OWNER is not None else None
    return owner if owner is not None and owner._running else None


def _close_libsumo_owner() -> None:
    """Close the open libsumo run (at exit, before its temporary folder is removed)."""
    owner = _libsumo_owner()
    if owner is not None:
        owner._abort()


register_exit_hook(_close_libsumo_owner)


class SumoSession:
    """Start, watch and close the SUMO simulation of a plant (libsumo or TraCI; a mixin)."""

    def _direct(self, domain: str, name: str):
        """The simulation's ``domain.name`` getter, as libsumo's C function when it runs in libsumo.

        libsumo's Python wrapper only forwards to its C function (``edge_getLastStepVehicleNumber``
        for ``edge.getLastStepVehicleNumber``): calling that directly takes about a third less time
        in the hot loop of a sample's hundreds of reads. Under TraCI, the connection's method.
        """
        sim = self._sim
        fast = getattr(getattr(sim, "_libsumo", None), f"{domain}_{name}", None)
        return fast if fast is not None else getattr(getattr(sim, domain), name)

    def _command(self, run_dir: Path, routes: Path) -> list:
        cmd, self._edgedata_file = run_command(
            run_dir, routes, net_file=self.network.net_file, period=self.dt, seed=self._seed + self.sim_seed_offset,
            step_length=self.step_length, time_to_teleport=self.time_to_teleport,
            mode=self.mode, gui=self.gui, extra_args=self.sumo_args)
        return cmd

    def _start(self, cmd):
        global _LIBSUMO_OWNER
        if self.mode == "libsumo":
            try:
                import libsumo
            except ImportError as exc:  # pragma: no cover - install issue
                raise PlantError("libsumo is not installed (pip install libsumo)") from exc
            check_sumo_versions()
            if libsumo.simulation.isLoaded():
                logger.warning("libsumo had an open simulation; closing it")
                libsumo.close()
            libsumo.start(cmd)
            _LIBSUMO_OWNER = weakref.ref(self)
            self._sim = libsumo
        else:
            import traci
            label = f"sumoplant-{id(self)}-{self._run_count}"
            traci.start(cmd, label=label)
            self._sim = traci.getConnection(label)
        self._running = True

    def _check_libsumo_free(self):
        """Raise PlantError if another SumoPlant's libsumo run is open (libsumo mode only)."""
        owner = _libsumo_owner()
        if self.mode == "libsumo" and owner is not None and owner is not self:
            try:
                owner._check_alive()
            except PlantError:  # its run was closed behind its back: libsumo is free
                return
            raise PlantError(f"libsumo runs one simulation per process: plant {owner!r} is still "
                             "running; close() it first, or run plants in separate processes "
                             "(or with mode='traci')")

    def _check_alive(self):
        """Notice a libsumo run closed by something else; raise PlantError for a lost run."""
        if self._running and self.mode == "libsumo":
            owner = _LIBSUMO_OWNER() if _LIBSUMO_OWNER is not None else None
            if owner is not self or not self._sim.simulation.isLoaded():
                self._sim = None
                self._running = False
                self._lost = True
        if self._lost:
            raise PlantError(f"the libsumo simulation of {self!r} was closed by something else in "
                             "this process (libsumo runs one simulation per process) at "
                             f"t={self._t:g} s: its run and metrics are lost; reset() it")

    def _detach(self):
        """Mark the run closed and release the process's libsumo record; return the simulation."""
        global _LIBSUMO_OWNER
        sim, self._sim = self._sim, None
        self._running = False
        if _LIBSUMO_OWNER is not None and _LIBSUMO_OWNER() is self:
            _LIBSUMO_OWNER = None
        return sim

    def _abort(self):
        """Close the simulation without parsing (after an error)."""
        sim = self._detach()
        if sim is not None:
            try:
                sim.close()
            except Exception:  # noqa: BLE001 - closing after a failure
                logger.debug("closing SUMO after an error raised", exc_info=True)

    def _fail(self, exc, what):
        t = self._t
        self._abort()
        log = ""
        if self._run_dir is not None and (self._run_dir / "sumo.log").is_file():
            tail = (self._run_dir / "sumo.log").read_text(errors="replace").strip().splitlines()[-5:]
            log = ("; SUMO log: " + " | ".join(tail)) if tail else ""
        raise PlantError(f"SUMO failed while {what} at t={t:g} s: {exc}{log}") from exc
