"""A cell whose devices are reached over Zenoh: one session, one link, the ports."""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass, field

import zenoh

from adapters.zenoh.devices import (
    ZenohArm,
    ZenohArmGroup,
    ZenohCamera,
    ZenohPlanner,
    ZenohWorkspace,
)
from adapters.zenoh.keys import CellKeys
from adapters.zenoh.link import DeviceLink
from adapters.zenoh.session import ZenohOptions, open_session
from domain.cell import Cell

_log = logging.getLogger(__name__)

STARTUP_WAIT_S = 3.0
"""How long opening waits for the devices' liveliness tokens before going on without them
(a device that comes later is seen then)."""


@dataclass
class ZenohCell:
    session: zenoh.Session
    link: DeviceLink
    cell: Cell
    arms: list[ZenohArm] = field(default_factory=list)

    @classmethod
    def open(cls, options: ZenohOptions, name: str, *, cameras: Sequence[str],
             arms: Sequence[str], wait_s: float = STARTUP_WAIT_S) -> ZenohCell:
        session = open_session(options)
        try:
            link = DeviceLink(session, CellKeys(options.prefix, name))
            zenoh_arms = [ZenohArm(link, n) for n in arms]
        except BaseException:
            session.close()  # type: ignore[no-untyped-call]
            raise
        cell = Cell(name=name, adapters="zenoh",
                    cameras={n: ZenohCamera(link, n) for n in cameras},
                    arms={a.name: a for a in zenoh_arms}, planner=ZenohPlanner(link),
                    together=ZenohArmGroup(link, arms), workspace=ZenohWorkspace(link))
        for role, device in [*(("camera", n) for n in cameras), *(("arm", n) for n in arms),
                             ("planner", "planner")]:
            if not link.liveliness.wait_for(role, device, wait_s):
                _log.warning("%s %s is not on the network yet", role, device)
                wait_s = 0.0  # the rest are likely missing too: do not wait for each
        return cls(session, link, cell, zenoh_arms)

    def close(self) -> None:
        for arm in self.arms:
            arm.close()
        self.link.close()
        self.session.close()  # type: ignore[no-untyped-call]


