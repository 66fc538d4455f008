"""Networks from files: netconvert's conversion time per network size, the cache's, and the traffic
adapter's overhead on converted networks.

For each network: the shipped OpenDRIVE motorway and OSM town (scenarios/networks/), and OSM grids of
N x N blocks generated here (110 m blocks, a secondary street every third row, a building per block,
trees along the streets; the shape of scenarios/networks/town-blocks.osm, larger), these numbers:

* convert: ``sim.networks.convert`` into an empty cache (netconvert, and polyconvert for OSM), the best
  of ``--repeat``; hit: the same call again, answered from the cache (hashing the file's bytes);
* edges, lanes: of the converted network (not internal);
* then, as benchmarks/bench_traffic.py measures it, simulated seconds per second of SUMO stepping bare,
  of ``record_run`` (the adapter), their ratio (the issue's target: 1.2) and with the static world
  build included (``ratio+w``), on a scenario that drives on that network (the shipped scenarios'
  settings; the grids with osm-town's).

    python benchmarks/bench_networks.py [--seconds 10] [--repeat 2] [--grids 5 10 20] [--clock wall|cpu] [--quick]

``--quick``: the shipped networks and a 3 x 3 grid, 2 s, one repeat (a smoke run).
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))

#: Where an OSM grid is drawn (as the shipped town) and its block pitch, metres.
_LAT0, _LON0, _PITCH_M = 52.0, 13.0, 110.0


def osm_grid(blocks: int) -> str:
    """An OSM extract of ``blocks`` x ``blocks`` town blocks (module docstring)."""
    m_lat = 111_200.0
    m_lon = m_lat * math.cos(math.radians(_LAT0))
    nodes: list[str] = []
    ways: list[str] = []

    def node(x: float, y: float, tags: dict[str, str] | None = None) -> int:
        i = len(nodes) + 1
        head = f'  <node id="{i}" version="1" lat="{_LAT0 + y / m_lat:.7f}" lon="{_LON0 + x / m_lon:.7f}"'
        body = "".join(f'\n    <tag k="{k}" v="{v}"/>' for k, v in (tags or {}).items())
        nodes.append(f"{head}>{body}\n  </node>" if body else f"{head}/>")
        return i

    def way(refs: list[int], tags: dict[str, str]) -> None:
        body = "".join(f'\n    <nd ref="{r}"/>' for r in refs) + "".join(f'\n    <tag k="{k}" v="{v}"/>'
                                                                           for k, v in tags.items())
        ways.append(f'  <way id="{100_000 + len(ways)}" version="1">{body}\n  </way>')

    n, p = blocks + 1, _PITCH_M
    grid = {(i, j): node(i * p, j * p) for i in range(n) for j in range(n)}
    for j in range(n):
        tags = {"highway": "secondary", "lanes": "4", "maxspeed": "50", "sidewalk": "both"} if j % 3 == 1 else \
            {"highway": "residential", "maxspeed": "30"}
        way([node(-90.0, j * p), *(grid[(i, j)] for i in range(n)), node((n - 1) * p + 90.0, j * p)], tags)
    for i in range(n):
        way([node(i * p, -90.0), *(grid[(i, j)] for j in range(n)), node(i * p, (n - 1) * p + 90.0)],
            {"highway": "residential", "maxspeed": "30"})
    for i in range(blocks):
        for j in range(blocks):
            x0, y0, x1, y1 = i * p + 14, j * p + 14, (i + 1) * p - 14, (j + 1) * p - 14
            corners = [node(x0, y0), node(x1, y0), node(x1, y1), node(x0, y1)]
            way([*corners, corners[0]], {"building": "yes", "building:levels": str(2 + (i + j) % 4)})
            node(i * p + 40.0, j * p + 9.0, {"natural": "tree"})
    return "\n".join(['<?xml version="1.0" encoding="UTF-8"?>', '<osm version="0.6" generator="bench_networks">',
                      *nodes, *ways, "</osm>"]) + "\n"


def _scenario(folder: Path, name: str, net: Path, base: str) -> Path:
    """A scenario file driving on ``net``: the shipped scenario ``base``'s file with its net_file replaced."""
    text = (ROOT / "scenarios" / f"{base}.toml").read_text()
    lines = [f'net_file = "{net}"' if ln.startswith("net_file") else
             (f'name = "{name}"' if ln.startswith("name =") else ln) for ln in text.splitlines()]
    path = folder / f"{name}.toml"
    path.write_text("\n".join(lines) + "\n")
    return path


def conversion(kind: str, path: Path, repeat: int, sidewalks: bool) -> tuple[float, float, int, int]:
    """(best cold conversion seconds, cache-hit seconds, edges, lanes) of ``path``."""
    import sumolib

    from sim import networks

    cold = []
    for _ in range(repeat):
        with tempfile.TemporaryDirectory(prefix="rvd-bench-networks-") as cache:
            os.environ["RVD_CACHE_DIR"] = cache
            networks._sumo_version.cache_clear()  # as a fresh process would: one netconvert --version
            t0 = time.perf_counter()
            networks.convert(kind, path, sidewalks=sidewalks)
            cold.append(time.perf_counter() - t0)
            t1 = time.perf_counter()
            done = networks.convert(kind, path, sidewalks=sidewalks)
            hit = time.perf_counter() - t1
            assert done.hit
            net = sumolib.net.readNet(str(done.net))
    edges = [e for e in net.getEdges() if e.getFunction() != "internal"]
    return min(cold), hit, len(edges), sum(e.getLaneNumber() for e in edges)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seconds", type=float, default=10.0, help="simulated seconds per traffic measurement")
    parser.add_argument("--repeat", type=int, default=2, help="runs per measurement; the best counts")
    parser.add_argument("--grids", type=int, nargs="*", default=[5, 10, 20], help="OSM grids of N x N blocks")
    parser.add_argument("--quick", action="store_true", help="shipped networks and a 3 x 3 grid, 2 s, one repeat")
    parser.add_argument("--no-traffic", action="store_true", help="conversion times only")
    parser.add_argument("--clock", choices=("wall", "cpu"), default="wall",
                        help="time the traffic with the wall clock or the process's CPU time (steadier when shared)")
    args = parser.parse_args()
    if args.quick:
        args.seconds, args.repeat, args.grids = 2.0, 1, [3]

    from bench_traffic import _in_child

    from harness.scenario import load_scenario

    cache = os.environ.get("RVD_CACHE_DIR")
    with tempfile.TemporaryDirectory(prefix="rvd-bench-networks-") as tmp:
        folder = Path(tmp)
        cases = [("opendrive-motorway", "opendrive", ROOT / "scenarios" / "networks" / "motorway-onramp.xodr",
                  ROOT / "scenarios" / "opendrive-motorway.toml"),
                 ("osm-town", "osm", ROOT / "scenarios" / "networks" / "town-blocks.osm",
                  ROOT / "scenarios" / "osm-town.toml")]
        for blocks in args.grids:
            osm = folder / f"grid{blocks}.osm"
            osm.write_text(osm_grid(blocks))
            scenario = _scenario(folder, f"grid{blocks}", osm, "osm-town")
            cases.append((f"osm-grid-{blocks}x{blocks}", "osm", osm, scenario))
        print(f"conversion: best of {args.repeat} into an empty cache; traffic: {args.seconds:g} simulated s, "
              f"best of {args.repeat}, {args.clock} clock; rates in simulated s per second")
        print(f"{'network':<20} {'file kB':>8} {'convert_s':>9} {'hit_s':>7} {'edges':>6} {'lanes':>6} "
              f"{'bare':>7} {'adapter':>8} {'ratio':>6} {'ratio+w':>7} {'world_s':>8}")
        for name, kind, path, scenario in cases:
            s = load_scenario(scenario)
            sidewalks = s.traffic.sumo.pedestrians_per_hour > 0
            convert_s, hit_s, edges, lanes = conversion(kind, path, args.repeat, sidewalks)
            row = (f"{name:<20} {path.stat().st_size / 1e3:8.1f} {convert_s:9.3f} {hit_s:7.4f} {edges:6d} "
                   f"{lanes:6d}")
            if not args.no_traffic:
                os.environ["RVD_CACHE_DIR"] = str(folder / "cache")  # converted once, then shared by the runs
                bare_s, _, step_s, world_s, _ = _in_child(str(scenario), args.seconds, args.repeat, args.clock)
                sec = args.seconds
                row += (f" {sec / bare_s:7.1f} {sec / step_s:8.1f} {step_s / bare_s:6.2f} "
                        f"{(step_s + world_s) / bare_s:7.2f} {world_s:8.2f}")
            print(row, flush=True)
    if cache is None:
        os.environ.pop("RVD_CACHE_DIR", None)
    else:
        os.environ["RVD_CACHE_DIR"] = cache
    print("convert_s: netconvert (+ polyconvert for OSM) into an empty cache, with sha256 and netconvert --version;")
    print("hit_s: the same conversion answered from the cache; bare: SUMO stepping alone; adapter: record_run;")
    print("ratio = adapter / bare; ratio+w: with the static world build (world_s seconds, once per run)")


if __name__ == "__main__":
    main()
