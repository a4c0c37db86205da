"""The highway with off-ramps, built at run time with SUMO's ``netconvert``.

The main road runs along the x axis from ``x = 0`` to ``x = length``; every
off-ramp leaves its rightmost lane (SUMO lane index 0). Node positions are
corrected after a first build so that the rightmost main lane ends *exactly*
at each exit position: that point is the diverge, where a vehicle has to be in
lane 0 to take the ramp.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence
from xml.sax.saxutils import quoteattr

from gitsr.envs.sumo import cached_build, default_cache_root, netconvert, sumo_home, write_plain_xml  # noqa: F401

__all__ = ["RoadNetwork", "build_network", "cached_network", "default_cache_root", "sumo_home"]

_TOLERANCE = 0.01  # metres between a diverge and its nominal exit position
VEHICLE_LENGTH = 5.0  #: m, every vehicle type's length
MIN_GAP = 2.5  #: m, every vehicle type's standstill gap to its leader (SUMO's minGap)
VTYPE_ACCEL = 2.6  #: m/s², every vehicle type's acceleration (its SUMO models' ``accel``)
VTYPE_DECEL = 4.5  #: m/s², every vehicle type's comfortable deceleration (``decel``)
VTYPE_TAU = 1.0  #: s, every vehicle type's desired time headway (``tau``, SUMO's default)


@dataclass(frozen=True)
class RoadNetwork:
    """A built road: its files and the lane lookups the environment needs.

    Attributes:
        net_file: the ``.net.xml`` written by netconvert.
        length: length of the main road in metres (``x_road``).
        n_lanes: lanes of the main road.
        exits: x position of each diverge, increasing.
        v_max: speed limit of every lane (m/s).
        main_edges: ids of the main-road edges, ``main0`` ends at the first exit.
        ramp_edges: ids of the ramps, ``ramp1`` leaves at the first exit.
        main_lane: lane id -> main-road lane index, for main lanes and the
            junction-internal lanes that continue along the main road.
        ramp_lane: lane id -> ramp number (1-based), for ramp lanes and the
            junction-internal lanes that lead onto them.
        edge_start: main edge id -> x position where the edge begins.
    """

    net_file: Path
    length: float
    n_lanes: int
    exits: tuple[float, ...]
    v_max: float
    main_edges: tuple[str, ...]
    ramp_edges: tuple[str, ...]
    main_lane: dict[str, int] = field(repr=False)
    ramp_lane: dict[str, int] = field(repr=False)
    edge_start: dict[str, float] = field(repr=False)

    def main_route(self, from_edge: int = 0) -> list[str]:
        """Edges from main edge ``from_edge`` to the end of the main road."""
        return list(self.main_edges[from_edge:])

    def exit_route(self, exit_number: int, from_edge: int = 0) -> list[str]:
        """Edges from main edge ``from_edge`` onto ramp ``exit_number`` (1-based)."""
        return list(self.main_edges[from_edge:exit_number]) + [self.ramp_edges[exit_number - 1]]

    def locate(self, x: float) -> tuple[int, float]:
        """(main edge index, position on that edge) of the point ``x`` of the main road.

        Raises ``ValueError`` for a point off the road or inside a diverge junction, where no
        vehicle can be placed."""
        if not 0.0 <= x <= self.length:
            raise ValueError(f"x={x} is off the main road [0, {self.length}]")
        for k, (diverge, edge) in enumerate(zip(self.exits, self.main_edges[1:])):
            if diverge <= x < self.edge_start[edge]:
                raise ValueError(f"x={x} lies inside the diverge junction of exit {k + 1}, "
                                 f"[{diverge:g}, {self.edge_start[edge]:.1f}); SUMO cannot place a vehicle there "
                                 "(it would start at the junction's start instead)")
        for k, edge in reversed(list(enumerate(self.main_edges))):
            start = self.edge_start[edge]
            if x >= start:
                return k, x - start
        raise AssertionError("unreachable: main0 starts at 0")


def _check_geometry(length: float, n_lanes: int, exits: Sequence[float], ramp_length: float) -> None:
    if length <= 0:
        raise ValueError(f"road length must be positive, got {length}")
    if n_lanes < 1:
        raise ValueError(f"n_lanes must be at least 1, got {n_lanes}")
    if len(exits) == 0:
        raise ValueError("at least one exit is needed")
    if list(exits) != sorted(exits) or len(set(exits)) != len(exits):
        raise ValueError(f"exit positions must be strictly increasing, got {list(exits)}")
    # netconvert needs room for the diverge junction (about 17 m) on either side
    gaps = [exits[0]] + [b - a for a, b in zip(exits, exits[1:])] + [length - exits[-1]]
    if min(gaps) < 25.0:
        raise ValueError(
            f"exits {list(exits)} on a {length} m road leave less than 25 m between the road ends "
            "and the exits or between two exits; netconvert cannot fit the diverge junctions"
        )
    if ramp_length < 10.0:
        raise ValueError(f"ramp_length must be at least 10 m, got {ramp_length}")


def _write_plain_xml(directory: Path, length: float, n_lanes: int, exits: Sequence[float],
                     node_x: Sequence[float], v_max: float, ramp_length: float) -> None:
    nodes = ['<node id="start" x="0" y="0"/>']
    nodes += [f'<node id="d{k + 1}" x="{x:.4f}" y="0"/>' for k, x in enumerate(node_x)]
    nodes.append(f'<node id="end" x="{length:.4f}" y="0"/>')
    # ramps leave at a shallow angle (about 1:3), like a real diverge
    nodes += [
        f'<node id="r{k + 1}" x="{x + 0.95 * ramp_length:.4f}" y="{-0.32 * ramp_length:.4f}"/>'
        for k, x in enumerate(node_x)
    ]
    chain = ["start"] + [f"d{k + 1}" for k in range(len(exits))] + ["end"]
    edges = [
        f'<edge id="main{k}" from="{a}" to="{b}" numLanes="{n_lanes}" speed="{v_max}"/>'
        for k, (a, b) in enumerate(zip(chain, chain[1:]))
    ]
    edges += [
        f'<edge id="ramp{k + 1}" from="d{k + 1}" to="r{k + 1}" numLanes="1" speed="{v_max}"/>'
        for k in range(len(exits))
    ]
    connections = []
    for k in range(len(exits)):
        connections += [
            f'<connection from="main{k}" to="main{k + 1}" fromLane="{lane}" toLane="{lane}"/>'
            for lane in range(n_lanes)
        ]
        connections.append(f'<connection from="main{k}" to="ramp{k + 1}" fromLane="0" toLane="0"/>')
    write_plain_xml(directory, nodes, edges, connections)


def _read_lanes(net_file: Path, n_exits: int, n_lanes: int):
    import sumolib

    net = sumolib.net.readNet(str(net_file), withInternal=True)
    main_edges = tuple(f"main{k}" for k in range(n_exits + 1))
    main_lane: dict[str, int] = {}
    ramp_lane: dict[str, int] = {}
    edge_start: dict[str, float] = {}
    for edge_id in main_edges:
        edge = net.getEdge(edge_id)
        edge_start[edge_id] = edge.getLanes()[0].getShape()[0][0]
        for lane in edge.getLanes():
            main_lane[lane.getID()] = lane.getIndex()
    for k in range(n_exits):
        ramp_lane[net.getEdge(f"ramp{k + 1}").getLanes()[0].getID()] = k + 1
        for connections in net.getEdge(f"main{k}").getOutgoing().values():
            for conn in connections:
                via = conn.getViaLaneID()
                if not via:
                    raise RuntimeError(f"netconvert built no junction-internal lane for {conn}")
                if conn.getTo().getID().startswith("ramp"):
                    ramp_lane[via] = k + 1
                else:
                    main_lane[via] = conn.getFromLane().getIndex()
    diverges = [net.getEdge(f"main{k}").getLanes()[0].getShape()[-1][0] for k in range(n_exits)]
    if len(main_lane) != n_lanes * (2 * n_exits + 1):
        raise RuntimeError(f"unexpected lanes in {net_file}: {sorted(main_lane)}")
    return main_edges, main_lane, ramp_lane, edge_start, diverges


def build_network(
    directory: str | os.PathLike,
    length: float = 400.0,
    n_lanes: int = 3,
    exits: Sequence[float] = (250.0, 370.0),
    v_max: float = 25.0,
    ramp_length: float = 60.0,
) -> RoadNetwork:
    """Build the highway with ``netconvert`` into ``directory``.

    Args:
        directory: folder for the plain XML inputs and the ``.net.xml``.
        length: main-road length in metres (default ``400``).
        n_lanes: main-road lanes (default ``3``).
        exits: x position of each off-ramp's diverge (default ``(250, 370)``).
        v_max: speed limit of every lane, m/s (default ``25``).
        ramp_length: length of each one-lane ramp in metres (default ``60``).

    Raises:
        ValueError: on a geometry that cannot be built.
        RuntimeError: if netconvert fails, naming its error.
    """
    exits = tuple(float(x) for x in exits)
    _check_geometry(length, n_lanes, exits, ramp_length)
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    node_x = list(exits)
    # the junction shape pushes the diverge away from the node; shift the nodes until it sits on the exit
    for _ in range(5):
        _write_plain_xml(directory, length, n_lanes, exits, node_x, v_max, ramp_length)
        net_file = netconvert(directory)
        main_edges, main_lane, ramp_lane, edge_start, diverges = _read_lanes(net_file, len(exits), n_lanes)
        errors = [d - x for d, x in zip(diverges, exits)]
        if max(abs(e) for e in errors) < _TOLERANCE:
            break
        node_x = [x - e for x, e in zip(node_x, errors)]
    else:
        raise RuntimeError(f"could not place the diverges at {list(exits)}: they end at {diverges}")
    return RoadNetwork(
        net_file=net_file,
        length=float(length),
        n_lanes=int(n_lanes),
        exits=exits,
        v_max=float(v_max),
        main_edges=main_edges,
        ramp_edges=tuple(f"ramp{k + 1}" for k in range(len(exits))),
        main_lane=main_lane,
        ramp_lane=ramp_lane,
        edge_start=edge_start,
    )


def write_vtypes(path: str | os.PathLike, v_max: float, cav_exits: int) -> None:
    """Write the vehicle types: HDVs (IDM + LC2013) and one CAV type per exit."""
    common = (f'length="{VEHICLE_LENGTH:g}" minGap="{MIN_GAP:g}" accel="{VTYPE_ACCEL:g}" decel="{VTYPE_DECEL:g}" '
              f'emergencyDecel="9" tau="{VTYPE_TAU:g}" maxSpeed="{v_max}"')
    colours = ["1,0.85,0", "0.1,0.4,1", "1,0.3,0.8", "0.6,0.2,1"]
    rows = [f'<vType id="hdv" carFollowModel="IDM" laneChangeModel="LC2013" {common} color="0,0.7,0"/>']
    rows += [
        f'<vType id="cav{k + 1}" carFollowModel="IDM" laneChangeModel="LC2013" {common} '
        f'color={quoteattr(colours[k % len(colours)])}/>'
        for k in range(cav_exits)
    ]
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}")
    tmp.write_text("<additional>\n  " + "\n  ".join(rows) + "\n</additional>\n")
    os.replace(tmp, path)  # atomic: another process never reads half a file


def cached_network(cache_root: str | os.PathLike, **params) -> RoadNetwork:
    """:func:`build_network` once per geometry: reuse the build in ``cache_root`` when present.

    The key is the geometry and the SUMO version, so a SUMO upgrade rebuilds; see
    :func:`gitsr.envs.sumo.cached_build` (atomic, damaged entries rebuilt).
    """
    params = {k: (list(map(float, v)) if k == "exits" else v) for k, v in sorted(params.items())}

    def build(folder: Path) -> dict:
        net = build_network(folder, **params)
        return {k: v for k, v in vars(net).items() if k != "net_file"}

    def load(folder: Path, data: dict) -> RoadNetwork:
        for name in ("exits", "main_edges", "ramp_edges"):
            data[name] = tuple(data[name])
        net = RoadNetwork(net_file=folder / "net.net.xml", **data)
        if not net.net_file.is_file():
            raise OSError(f"{net.net_file} is missing")
        return net

    return cached_build(cache_root, "", params, build, load)
