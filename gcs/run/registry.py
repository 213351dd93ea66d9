"""Which feature modules a live run has, in hook order: the one list a new feature joins.

Every module of a run is built here and nowhere else; the orchestrator, launch and resume
reach them only through ctx.hooks (gcs.core.module.HookBus) and the context's ports.
"""

from __future__ import annotations

from typing import Any

from gcs.core.module import RunContext, RunModule
from gcs.modules.airborne_guard import AirborneGuard
from gcs.modules.authority_watch import AuthorityWatch
from gcs.modules.console_feed import ConsoleFeed
from gcs.modules.cruise_watch import CruiseWatch
from gcs.modules.delivery_watch import DeliveryWatch
from gcs.modules.discovery import Discovery
from gcs.modules.drop_watch import DropWatch
from gcs.modules.embedded import EmbeddedVehicles
from gcs.modules.estimator import LiveEstimator, estimates_live
from gcs.modules.fence import GeoFence
from gcs.modules.flight_watch import FlightWatch
from gcs.modules.geo_outputs import GeoOutputs
from gcs.modules.ground_layer import GroundLayer
from gcs.modules.level_watch import LevelWatch
from gcs.modules.operator import OperatorCommands
from gcs.modules.preflight import Preflight
from gcs.modules.run_record import ResumeRecord
from gcs.modules.signed_links import SignedLinks
from gcs.modules.statustext_watch import StatusTextWatch
from gcs.modules.zones import LiveZones, has_zones


def run_modules(ctx: RunContext, saved: Any) -> list[RunModule]:
    """The modules of one live run, in hook order; `saved`: what a crashed run left
    (gcs.run.resume.SavedRun), or None."""
    # Hook order: the simulators first (on_start brings them up before the ground layer
    # joins their robots; close runs in reverse, so the bridge closes before them); flight
    # phases before drops (a take-off gates the sensor fallback); on_finish in this order
    # puts the cause (a lost vehicle) before its effect. GeoFence, then Preflight:
    # on_prepared fences a drone, then checks it before arming. AirborneGuard sees each
    # drone before anything is sent to it or recorded of it.
    modules: list[RunModule] = [
        EmbeddedVehicles(ctx), AirborneGuard(ctx),
        SignedLinks(ctx, saved.timestamps if saved else None),
        FlightWatch(ctx), DropWatch(ctx), DeliveryWatch(ctx), CruiseWatch(ctx),
        GroundLayer(ctx), ConsoleFeed(ctx),
        GeoOutputs(ctx),
        GeoFence(ctx), Preflight(ctx), ResumeRecord(ctx, saved.record if saved else None),
        StatusTextWatch(ctx), OperatorCommands(ctx), Discovery(ctx),
        AuthorityWatch(ctx)]
    estimator = LiveEstimator(ctx) if estimates_live(ctx.scenario) else None
    if estimator is not None:
        modules.append(estimator)
    if has_zones(ctx.scenario):
        modules += [LiveZones(ctx, estimator), LevelWatch(ctx, estimator)]
    if ctx.options.web is not None:
        modules.append(_web_map(ctx))
    return modules


def _web_map(ctx: RunContext) -> RunModule:
    """The live map (aiohttp imported only when asked for); a port in use is the user's."""
    from gcs.errors import UserError
    from gcs.modules.web.module import WebMap

    address = ctx.options.web
    try:
        return WebMap(ctx, address, tiles=ctx.options.tiles)
    except OSError as exc:
        raise UserError(f"--web {address.host}:{address.port}: cannot listen there: "
                        f"{exc.strerror or exc}") from None
