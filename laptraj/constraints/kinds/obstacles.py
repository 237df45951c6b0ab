"""``obstacles: [...]`` and ``clearance``: keep-out spheres and boxes.

Each obstacle is ``sphere: {center, radius}`` (a disc in 2-D) or
``box: {min, max}``; every sample and every segment between consecutive
samples keeps at least ``clearance`` (default 0) from each.
"""

from __future__ import annotations

from typing import Any

from laptraj.constraints import values
from laptraj.constraints.kinds.base import Context, Kind
from laptraj.constraints.system import Obstacle
from laptraj.errors import ConstraintError, InputError
from laptraj.io.yamlfile import line_of


def _read(data: dict[str, Any], source: str) -> dict[str, Any]:
    out: dict[str, Any] = {"obstacles": [], "clearance": 0.0}
    at = line_of(data, source)
    if "clearance" in data:
        out["clearance"] = values.length(data["clearance"], f"{at}: clearance")
    raw = data.get("obstacles")
    if raw is None:
        return out
    if not isinstance(raw, list):
        raise InputError(f"{line_of(raw, source) if getattr(raw, 'line', 0) else at}: "
                         "'obstacles' must be a list")
    list_at = line_of(raw, source)
    for j, entry in enumerate(raw):
        where = f"{line_of(entry, source) if getattr(entry, 'line', 0) else list_at}: " \
            f"obstacles[{j}]"
        if not isinstance(entry, dict) or len(entry) != 1 or next(iter(entry)) not in (
                "sphere", "box"):
            raise InputError(f"{where}: expected one of 'sphere: {{center, radius}}' or "
                             "'box: {min, max}'")
        shape, body = next(iter(entry.items()))
        if shape == "sphere":
            body = values.mapping(body, ("center", "radius"), f"{where}: sphere")
            center = values.coordinates(body["center"], f"{where}: sphere: center")
            radius = values.number(body["radius"], f"{where}: sphere: radius")
            values.beyond(radius, f"{where}: sphere: radius")
            if radius <= 0:
                raise InputError(f"{where}: sphere: radius must be positive, got {radius!r}")
            out["obstacles"].append(("sphere", where, center, radius))
        else:
            lo, hi = values.box(body, f"{where}: box")
            _check_thickness(lo, hi, out["clearance"], where)
            out["obstacles"].append(("box", where, lo, hi))
    return out


def _check_thickness(lo, hi, clearance: float, where: str) -> None:
    """A box with no thickness along an axis keeps nothing out unless a clearance does:
    a path touching it only at distance 0 may cross it (as a sphere of radius 0)."""
    flat = next((j for j, (a, b) in enumerate(zip(lo, hi, strict=True)) if a == b), None)
    if flat is not None and clearance == 0:
        raise InputError(f"{where}: box: min[{flat}] = max[{flat}] = {lo[flat]!r}: a box of no "
                         "thickness keeps nothing out (a path may cross it); give it a "
                         "thickness, or a clearance")


def _compile(part: dict[str, Any], ctx: Context) -> None:
    ctx.builder.clearance = part["clearance"]
    for shape, where, a, b in part["obstacles"]:
        if shape == "sphere":
            ctx.builder.obstacles.append(
                Obstacle("sphere", where, center=ctx.vector(a, f"{where}: center"), radius=b))
        else:
            ctx.builder.obstacles.append(Obstacle(
                "box", where, lo=ctx.vector(a, f"{where}: min"), hi=ctx.vector(b, f"{where}: max")))


def _check(system, ctx: Context) -> None:
    """A target, ball or region that no point clear of an obstacle can meet."""
    cl = system.clearance
    for ob in system.obstacles:
        name = f"{ob.where.split(': ')[-1]} ({ob.where.split(': ')[0]})"
        for i, (target, _, where) in sorted(ctx.builder.equalities.items()):
            gap = float(ob.distance(target[None])[0])
            if gap < cl:
                raise ConstraintError(
                    f"{where}: the target of sample {i} is inside {name} or within the "
                    f"clearance {cl:g} of it (distance {gap:.6g})")
        for ball in system.balls:
            gap = float(ob.distance(ball.center[None])[0])
            if ob.shape == "sphere":
                reach = gap + ball.radius
            else:
                reach = gap + ball.radius if gap >= 0 else ball.radius - (-gap)
            if reach < cl:
                raise ConstraintError(
                    f"{ball.where}: the tolerance ball of sample {ball.index} lies inside {name} "
                    f"with its clearance {cl:g}")
        for box in system.regions:
            if ob.farthest(box.lo, box.hi) < cl:
                raise ConstraintError(
                    f"{box.where}: the region of sample {box.index} cannot be reached: it lies "
                    f"inside {name} with its clearance {cl:g}")


KIND = Kind(name="obstacle", top_keys=("obstacles", "clearance"), read=_read, compile=_compile,
            check=_check)
