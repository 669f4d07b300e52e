"""Procedural object families with semantic part labels and random graspable sizes.

Every family builds its object from a few watertight parts (revolved profiles, cylinders,
boxes, convex hulls, swept tubes) concatenated without merging vertices, so each part stays
watertight on its own and the whole mesh has no open edges. Parts that meet overlap by about a
millimetre (``_OVERLAP``) instead of sharing a face: a face buried inside another part then lies
strictly inside it, which is how the point sampler recognises and skips hidden faces.

Frames: the mesh is centred on its bounding-box centre. Upright objects (bottle, mug, bowl,
can, cylinder, box, spray bottle, ring) stand along +z; tools (knife, hammer, spatula,
flashlight, screwdriver) lie along +x with the working end at +x and their flat side facing z.

Sizes are drawn for a Shadow Hand: wrap diameters of about 3-9 cm, lengths of 8-25 cm, and no
object longer than 26 cm. The ranges are in each builder; ``params`` records what was drawn.
"""

from __future__ import annotations

import re
import zlib
from collections.abc import Callable

import numpy as np
import trimesh

from data_prep.objects.asset import ObjectAsset

_OVERLAP = 0.0015  # m, how far touching parts interpenetrate (see module docstring)
_SECTIONS = 32

# z → x: tools are built along z and laid along x.
_Z_TO_X = trimesh.transformations.rotation_matrix(np.pi / 2, [0, 1, 0])


class ProceduralObject(ObjectAsset):
    """An :class:`ObjectAsset` made by :func:`generate_object` (``source == "procedural"``)."""


# (part name, or one part name per face; mesh)
Parts = list[tuple["str | np.ndarray", trimesh.Trimesh]]


# ---------------------------------------------------------------------------------------------
# watertight building blocks


def _clean(mesh: trimesh.Trimesh) -> trimesh.Trimesh:
    mesh = trimesh.Trimesh(mesh.vertices, mesh.faces, process=True)
    trimesh.repair.fix_normals(mesh)
    return mesh


def _revolve(profile: list[tuple[float, float]], sections: int = _SECTIONS) -> trimesh.Trimesh:
    """Solid of revolution about z of a (radius, z) profile that starts and ends on the axis."""
    return _clean(trimesh.creation.revolve(np.asarray(profile, dtype=float), sections=sections))


def _cylinder(radius: float, z0: float, z1: float, sections: int = _SECTIONS) -> trimesh.Trimesh:
    return _clean(
        trimesh.creation.cylinder(radius, segment=[[0, 0, z0], [0, 0, z1]], sections=sections)
    )


def _frustum(r0: float, r1: float, z0: float, z1: float) -> trimesh.Trimesh:
    return _revolve([(0, z0), (r0, z0), (r1, z1), (0, z1)])


def _box(
    extents: tuple[float, float, float], center: tuple[float, float, float]
) -> trimesh.Trimesh:
    box = trimesh.creation.box(extents=extents)
    box.apply_translation(center)
    return _clean(box)


def _hull(points: np.ndarray) -> trimesh.Trimesh:
    return _clean(trimesh.convex.convex_hull(np.asarray(points, dtype=float)))


def _tube(path: np.ndarray, radius: float, plane_normal: np.ndarray, sides: int = 16):
    """A capped circular tube along a polyline lying in the plane with normal ``plane_normal``."""
    path = np.asarray(path, dtype=float)
    b = np.asarray(plane_normal, dtype=float) / np.linalg.norm(plane_normal)
    tangents = np.gradient(path, axis=0)
    tangents /= np.linalg.norm(tangents, axis=1, keepdims=True)
    normals = np.cross(b, tangents)
    angles = np.linspace(0, 2 * np.pi, sides, endpoint=False)
    ring = np.cos(angles)[None, :, None] * normals[:, None] + np.sin(angles)[None, :, None] * b
    verts = (path[:, None] + radius * ring).reshape(-1, 3)
    k = len(path)
    faces = []
    for i in range(k - 1):
        for j in range(sides):
            a, c = i * sides + j, i * sides + (j + 1) % sides
            faces += [[a, c, c + sides], [a, c + sides, a + sides]]
    start, end = len(verts), len(verts) + 1
    verts = np.vstack([verts, path[0], path[-1]])
    for j in range(sides):
        faces.append([start, (j + 1) % sides, j])
        last = (k - 1) * sides
        faces.append([end, last + j, last + (j + 1) % sides])
    return _clean(trimesh.Trimesh(verts, np.asarray(faces), process=False))


def _torus(major: float, minor: float) -> trimesh.Trimesh:
    return _clean(trimesh.creation.torus(major, minor, major_sections=48, minor_sections=16))


def _label_by_normal(mesh: trimesh.Trimesh, top: str, side: str, bottom: str) -> Parts:
    """Label one convex primitive's faces top / side / bottom by normal (one watertight piece)."""
    nz = mesh.face_normals[:, 2]
    labels = np.where(nz > 0.9, top, np.where(nz < -0.9, bottom, side))
    return [(labels, mesh)]


def _lay_along_x(parts: Parts) -> Parts:
    for _, mesh in parts:
        mesh.apply_transform(_Z_TO_X)
    return parts


# ---------------------------------------------------------------------------------------------
# families: each takes a Generator and returns (parts, params)

Builder = Callable[[np.random.Generator], tuple[Parts, dict]]


def _u(rng: np.random.Generator, lo: float, hi: float) -> float:
    return round(float(rng.uniform(lo, hi)), 5)


def _bottle(rng):
    r, body_h = _u(rng, 0.025, 0.045), _u(rng, 0.08, 0.15)
    shoulder_h, neck_r = _u(rng, 0.02, 0.04), _u(rng, 0.010, 0.016)
    neck_h, cap_h = _u(rng, 0.02, 0.04), _u(rng, 0.012, 0.02)
    cap_r = round(neck_r + _u(rng, 0.001, 0.003), 5)
    top = body_h + shoulder_h
    body = _revolve([(0, 0), (r, 0), (r, body_h), (neck_r, top), (0, top)])
    neck = _cylinder(neck_r, top - _OVERLAP, top + neck_h)
    cap = _cylinder(cap_r, top + neck_h - _OVERLAP, top + neck_h + cap_h)
    params = dict(radius=r, body_height=body_h, shoulder_height=shoulder_h, neck_radius=neck_r,
                  neck_height=neck_h, cap_radius=cap_r, cap_height=cap_h)  # fmt: skip
    return [("body", body), ("neck", neck), ("cap", cap)], params


def _mug(rng):
    r, h = _u(rng, 0.03, 0.045), _u(rng, 0.07, 0.11)
    wall, floor = _u(rng, 0.003, 0.005), 0.006
    minor = _u(rng, 0.004, 0.007)
    major = round(min(_u(rng, 0.024, 0.034), (h - 0.015) / 2), 5)
    body = _revolve([(0, 0), (r, 0), (r, h), (r - wall, h), (r - wall, floor), (0, floor)])
    # half-circle handle on +x whose ends sit in the middle of the wall (hidden inside it)
    phi = np.linspace(-np.pi / 2, np.pi / 2, 24)
    cx, cz = r - wall / 2, h / 2
    path = np.stack([cx + major * np.cos(phi), np.zeros_like(phi), cz + major * np.sin(phi)], 1)
    handle = _tube(path, minor, plane_normal=np.array([0.0, 1.0, 0.0]))
    params = dict(radius=r, height=h, wall=wall, handle_radius=major, handle_thickness=minor)
    return [("body", body), ("handle", handle)], params


def _bowl(rng):
    r, depth = _u(rng, 0.05, 0.08), _u(rng, 0.04, 0.065)
    wall, bead = _u(rng, 0.003, 0.004), _u(rng, 0.0035, 0.005)
    theta = np.linspace(0, np.pi / 2, 12)
    outer = [(r * np.sin(t), depth - depth * np.cos(t)) for t in theta]
    inner = [((r - wall) * np.sin(t), depth - (depth - wall) * np.cos(t)) for t in theta[::-1]]
    body = _revolve(outer + inner, sections=40)
    rim = _torus(r - wall / 2, bead)
    rim.apply_translation([0, 0, depth])
    params = dict(radius=r, depth=depth, wall=wall, rim_thickness=bead)
    return [("rim", rim), ("body", body)], params


def _can(rng):
    r, h = _u(rng, 0.025, 0.045), _u(rng, 0.08, 0.16)
    parts = _label_by_normal(_cylinder(r, 0, h), "top", "body", "bottom")
    return parts, dict(radius=r, height=h, convex=True)


def _cylinder_family(rng):
    r, h = _u(rng, 0.015, 0.045), _u(rng, 0.06, 0.24)
    return [("body", _cylinder(r, 0, h))], dict(radius=r, height=h, convex=True)


def _box_family(rng):
    ext = (_u(rng, 0.03, 0.08), _u(rng, 0.03, 0.10), _u(rng, 0.05, 0.20))
    parts = _label_by_normal(_box(ext, (0, 0, 0)), "top", "side", "bottom")
    return parts, dict(extents=list(ext), convex=True)


def _ball(rng):
    r = _u(rng, 0.02, 0.05)
    return [("body", _clean(trimesh.creation.icosphere(3, radius=r)))], dict(radius=r, convex=True)


def _knife(rng):
    hl, hw, ht = _u(rng, 0.08, 0.11), _u(rng, 0.018, 0.025), _u(rng, 0.012, 0.018)
    bl, bh, bt = _u(rng, 0.09, 0.14), _u(rng, 0.02, 0.035), _u(rng, 0.0015, 0.0025)
    handle = _box((hl, hw, ht), (-hl / 2, 0, 0))
    # spine straight along +y edge, cutting edge curving up to the tip
    pts = []
    for z in (-bt / 2, bt / 2):
        pts += [(-_OVERLAP, -bh / 2, z), (-_OVERLAP, bh / 2, z), (bl, bh / 2 - 0.002, z * 0.5),
                (0.6 * bl, -bh / 2, z), (0.85 * bl, -bh / 6, z * 0.8)]  # fmt: skip
    blade = _hull(np.array(pts))
    params = dict(handle_length=hl, handle_width=hw, handle_thickness=ht, blade_length=bl,
                  blade_height=bh, blade_thickness=bt)  # fmt: skip
    return [("handle", handle), ("blade", blade)], params


def _hammer(rng):
    hl, hr = _u(rng, 0.16, 0.21), _u(rng, 0.011, 0.016)
    head_l, head_s = _u(rng, 0.07, 0.11), _u(rng, 0.02, 0.03)
    handle = _cylinder(hr, 0, hl + _OVERLAP)
    head = _box((head_l, head_s, head_s), (0, 0, hl + head_s / 2))
    params = dict(handle_length=hl, handle_radius=hr, head_length=head_l, head_size=head_s)
    return _lay_along_x([("handle", handle), ("head", head)]), params


def _spatula(rng):
    hl, hr = _u(rng, 0.10, 0.14), _u(rng, 0.007, 0.011)
    bl, bw, bt = _u(rng, 0.05, 0.08), _u(rng, 0.05, 0.08), 0.003
    neck_l = 0.03
    handle = _cylinder(hr, 0, hl)
    ang = np.linspace(0, 2 * np.pi, 16, endpoint=False)
    circle = np.stack([hr * np.cos(ang), hr * np.sin(ang), np.full_like(ang, hl - _OVERLAP)], 1)
    edge = np.array([[x, y, hl + neck_l] for x in (-bt / 2, bt / 2) for y in (-bw / 4, bw / 4)])
    neck = _hull(np.vstack([circle, edge]))
    plate = _box((bt, bw, bl), (0, 0, hl + neck_l - _OVERLAP + bl / 2))
    params = dict(handle_length=hl, handle_radius=hr, blade_length=bl, blade_width=bw)
    return _lay_along_x([("handle", handle), ("blade", neck), ("blade", plate)]), params


def _ring(rng):
    major, minor = _u(rng, 0.025, 0.045), _u(rng, 0.006, 0.012)
    return [("ring", _torus(major, minor))], dict(major_radius=major, minor_radius=minor)


def _spray_bottle(rng):
    r, h = _u(rng, 0.025, 0.04), _u(rng, 0.10, 0.15)
    neck_r, neck_h = _u(rng, 0.010, 0.014), _u(rng, 0.01, 0.02)
    hx, hy, hz = _u(rng, 0.04, 0.06), _u(rng, 0.025, 0.035), _u(rng, 0.03, 0.045)
    body = _cylinder(r, 0, h)
    neck = _cylinder(neck_r, h - _OVERLAP, h + neck_h)
    z_head = h + neck_h - _OVERLAP
    head_x = hx / 2 - neck_r  # the head juts out towards +x, where the nozzle points
    head = _box((hx, hy, hz), (head_x, 0, z_head + hz / 2))
    nozzle = _cylinder(0.005, 0, 0.012, sections=16)
    nozzle.apply_transform(_Z_TO_X)
    nozzle.apply_translation([head_x + hx / 2 - _OVERLAP, 0, z_head + 0.7 * hz])
    trigger = _box((0.008, 0.012, 0.035), (head_x + hx / 2 - 0.012, 0, z_head - 0.0175 + _OVERLAP))
    params = dict(radius=r, height=h, head_size=[hx, hy, hz])
    parts = [("body", body), ("body", neck), ("head", head), ("nozzle", nozzle)]
    return parts + [("trigger", trigger)], params


def _flashlight(rng):
    br, bl = _u(rng, 0.012, 0.02), _u(rng, 0.10, 0.17)
    head_r, head_l = round(br * _u(rng, 1.3, 1.7), 5), _u(rng, 0.03, 0.05)
    body = _cylinder(br, 0, bl)
    head = _frustum(br, head_r, bl - _OVERLAP, bl + head_l)
    switch = _box((0.006, 0.01, 0.014), (br + 0.002, 0, 0.6 * bl))
    params = dict(body_radius=br, body_length=bl, head_radius=head_r, head_length=head_l)
    return _lay_along_x([("body", body), ("head", head), ("switch", switch)]), params


def _screwdriver(rng):
    hl, hr = _u(rng, 0.08, 0.11), _u(rng, 0.012, 0.018)
    sl, sr = _u(rng, 0.06, 0.12), _u(rng, 0.0025, 0.004)
    handle = _cylinder(hr, 0, hl)
    shaft = _cylinder(sr, hl - _OVERLAP, hl + sl, sections=16)
    params = dict(handle_length=hl, handle_radius=hr, shaft_length=sl, shaft_radius=sr)
    return _lay_along_x([("handle", handle), ("shaft", shaft)]), params


# ---------------------------------------------------------------------------------------------
# the second set of families: random composites, superquadrics, blobs, plates, boxes of every
# aspect ratio, tools with handles of varied cross-section, kitchenware and toys. Each draws
# its whole object at 6-15 cm across (the largest extent), the DexGraspNet sample's scales.

_ACROSS = (0.06, 0.15)  # m, the largest extent of an object of the second set


def _ring_mesh(r_in: float, r_out: float, z0: float, z1: float) -> trimesh.Trimesh:
    """A flat washer about z (a through hole of radius ``r_in``): a closed revolved profile."""
    profile = [(r_in, z0), (r_out, z0), (r_out, z1), (r_in, z1), (r_in, z0)]
    return _clean(trimesh.creation.revolve(np.asarray(profile, dtype=float), sections=_SECTIONS))


def _radial(directions: np.ndarray, radius: np.ndarray, faces: np.ndarray) -> trimesh.Trimesh:
    """A star-shaped surface: each unit direction of a sphere mesh pushed to its radius."""
    return _clean(trimesh.Trimesh(directions * radius[:, None], faces, process=False))


def _superquadric(axes: tuple[float, float, float], e1: float, e2: float) -> trimesh.Trimesh:
    """Superellipsoid ``(|x/a|^(2/e2) + |y/b|^(2/e2))^(e2/e1) + |z/c|^(2/e1) = 1`` (convex for
    exponents up to 2), as an icosphere pushed radially onto it (one watertight piece)."""
    sphere = trimesh.creation.icosphere(3)
    u = sphere.vertices / np.linalg.norm(sphere.vertices, axis=1, keepdims=True)
    a, b, c = axes
    x, y, z = np.abs(u[:, 0]) / a, np.abs(u[:, 1]) / b, np.abs(u[:, 2]) / c
    f = (x ** (2 / e2) + y ** (2 / e2)) ** (e2 / e1) + z ** (2 / e1)
    # f is homogeneous of degree 2/e1 in the point: t·u lies on the surface for t = f^(-e1/2)
    return _radial(u, f ** (-e1 / 2), sphere.faces)


def _section(kind: str, width: float, height: float, n: int = 24) -> np.ndarray:
    """A convex cross-section (K, 2) of a handle, ``width`` × ``height`` across."""
    t = np.linspace(0, 2 * np.pi, n, endpoint=False)
    a, b = width / 2, height / 2
    if kind == "round":
        return np.stack([a * np.cos(t), a * np.sin(t)], 1)
    if kind == "oval" or kind == "flat":
        return np.stack([a * np.cos(t), b * np.sin(t)], 1)
    if kind == "square":  # superellipse of exponent 4: a square with rounded corners
        c, s_ = np.cos(t), np.sin(t)
        return np.stack([a * np.sign(c) * np.abs(c) ** 0.5, b * np.sign(s_) * np.abs(s_) ** 0.5], 1)
    if kind in ("hex", "octagon", "triangle"):
        k = {"hex": 6, "octagon": 8, "triangle": 3}[kind]
        corners = np.linspace(0, 2 * np.pi, k, endpoint=False) + np.pi / 2
        # corners rounded by a circle of a fifth of the size at each one
        rr = 0.2 * a
        pts = [
            ((a - rr) * np.cos(c0) + rr * np.cos(t), (b - rr) * np.sin(c0) + rr * np.sin(t))
            for c0 in corners
        ]
        return np.concatenate([np.stack(p, 1) for p in pts])
    raise ValueError(f"unknown cross-section {kind!r}")


SECTIONS = ("round", "oval", "square", "hex", "octagon", "triangle", "flat")


def _prism(section: np.ndarray, z0: float, z1: float, taper: float = 1.0) -> trimesh.Trimesh:
    """A straight handle along z from a convex section (scaled by ``taper`` at ``z1``)."""
    lo = np.c_[section, np.full(len(section), z0)]
    hi = np.c_[section * taper, np.full(len(section), z1)]
    return _hull(np.vstack([lo, hi]))


def _handle(rng: np.random.Generator, length: float, width: float) -> tuple[trimesh.Trimesh, dict]:
    """A tool handle along z from 0 to ``length`` with a random cross-section and taper."""
    kind = str(rng.choice(SECTIONS))
    aspect = 1.0 if kind in ("round", "hex", "octagon", "triangle") else _u(rng, 0.35, 0.8)
    taper = _u(rng, 0.75, 1.15)
    mesh = _prism(_section(kind, width, width * aspect), 0.0, length, taper)
    return mesh, dict(handle_section=kind, handle_width=width, handle_aspect=aspect,
                      handle_taper=taper)  # fmt: skip


def _fit_across(parts: Parts, rng: np.random.Generator, params: dict) -> Parts:
    """Scale the whole object so that its largest extent is a random size in ``_ACROSS``."""
    lo = np.min([m.bounds[0] for _, m in parts], axis=0)
    hi = np.max([m.bounds[1] for _, m in parts], axis=0)
    target = _u(rng, *_ACROSS)
    factor = target / float(np.max(hi - lo))
    for _, mesh in parts:
        mesh.apply_scale(factor)
    params["across"] = target
    return parts


def _within_across(parts: Parts, params: dict) -> Parts:
    """Scale the whole object (no draw) just enough to bring its largest extent into
    ``_ACROSS``, where its drawn proportions took it outside."""
    lo = np.min([m.bounds[0] for _, m in parts], axis=0)
    hi = np.max([m.bounds[1] for _, m in parts], axis=0)
    largest = float(np.max(hi - lo))
    factor = float(np.clip(largest, *_ACROSS)) / largest
    if factor != 1.0:
        for _, mesh in parts:
            mesh.apply_scale(factor)
        params["scaled"] = round(factor, 5)
    return parts


def _surface_point(
    mesh: trimesh.Trimesh, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """A random point on ``mesh`` (area-weighted, from ``rng``) and its face normal."""
    area = mesh.area_faces
    f = int(rng.choice(len(area), p=area / area.sum()))
    u, v = rng.random(2)
    if u + v > 1:
        u, v = 1 - u, 1 - v
    tri = mesh.triangles[f]
    return tri[0] + u * (tri[1] - tri[0]) + v * (tri[2] - tri[0]), mesh.face_normals[f]


_PRIMITIVES = ("box", "cylinder", "sphere", "superquadric", "capsule", "cone", "torus", "tube")


def _primitive(kind: str, rng: np.random.Generator, size: float) -> trimesh.Trimesh:
    """One primitive of ``kind`` about the origin, its axis along z, about ``size`` across,
    with random proportions."""
    r = size / 2
    if kind == "box":
        return _box((size * _u(rng, 0.3, 1), size * _u(rng, 0.3, 1), size), (0, 0, 0))
    if kind == "cylinder":
        rad = r * _u(rng, 0.25, 0.8)
        return _cylinder(rad, -r, r)
    if kind == "sphere":
        return _superquadric((r * _u(rng, 0.5, 1), r * _u(rng, 0.5, 1), r), 1.0, 1.0)
    if kind == "superquadric":
        axes = (r * _u(rng, 0.4, 1), r * _u(rng, 0.4, 1), r)
        return _superquadric(axes, _u(rng, 0.25, 1.8), _u(rng, 0.25, 1.8))
    if kind == "capsule":
        rad = r * _u(rng, 0.2, 0.5)
        return _clean(trimesh.creation.capsule(height=size - 2 * rad, radius=rad, count=[16, 8]))
    if kind == "cone":
        return _frustum(r * _u(rng, 0.4, 0.9), r * _u(rng, 0.05, 0.5), -r, r)
    if kind == "torus":
        minor = r * _u(rng, 0.12, 0.3)
        return _torus(r - minor, minor)
    if kind == "tube":  # a short pipe: a through hole along z
        r_out = r * _u(rng, 0.5, 1.0)
        return _ring_mesh(r_out * _u(rng, 0.45, 0.8), r_out, -r, r)
    raise ValueError(f"unknown primitive {kind!r}")


def _composite(rng):
    """1-4 random primitives, each attached where a random point of an earlier one lies and
    sunk into it by a few millimetres (so the union is one object), tilted at a random joint
    angle about the surface normal there."""
    n_parts = int(rng.choice([1, 2, 3, 4], p=[0.1, 0.3, 0.3, 0.3]))
    parts: Parts = []
    kinds = []
    for k in range(n_parts):
        kind = str(rng.choice(_PRIMITIVES))
        size = _u(rng, 0.04, 0.09) if k == 0 else _u(rng, 0.02, 0.07)
        mesh = _primitive(kind, rng, size)
        if k:
            _, parent = parts[int(rng.integers(len(parts)))]
            point, normal = _surface_point(parent, rng)
            # the part's -z end (or its side, for flat parts) goes into the parent
            tilt = rng.normal(0, np.deg2rad(25))
            axis = np.cross(normal, rng.normal(size=3))
            axis /= np.linalg.norm(axis) + 1e-12
            direction = trimesh.transformations.rotation_matrix(tilt, axis)[:3, :3] @ normal
            align = trimesh.geometry.align_vectors([0, 0, 1], direction)
            spin = trimesh.transformations.rotation_matrix(rng.uniform(0, 2 * np.pi), [0, 0, 1])
            mesh.apply_transform(align @ spin)
            depth = max(3 * _OVERLAP, 0.25 * (mesh.bounds[1] - mesh.bounds[0]).min())
            reach = float(np.max(-(mesh.vertices @ direction)))  # how far it extends back
            mesh.apply_translation(point + direction * (reach - depth))
        parts.append((kind, mesh))
        kinds.append(kind)
    params = dict(parts=kinds)
    return _fit_across(parts, rng, params), params


def _superquadric_family(rng):
    e1, e2 = _u(rng, 0.2, 1.8), _u(rng, 0.2, 1.8)
    axes = (_u(rng, 0.3, 1.0), _u(rng, 0.3, 1.0), 1.0)
    params = dict(axes=list(axes), e1=e1, e2=e2, convex=True)
    return _fit_across([("body", _superquadric(axes, e1, e2))], rng, params), params


def _blob(rng):
    """An irregular stone: an ellipsoid with random bumps and dents (star-shaped, so one
    watertight surface)."""
    sphere = trimesh.creation.icosphere(3)
    u = sphere.vertices / np.linalg.norm(sphere.vertices, axis=1, keepdims=True)
    axes = np.array([_u(rng, 0.45, 1.0), _u(rng, 0.6, 1.0), 1.0])
    radius = 1.0 / np.sqrt(np.sum((u / axes) ** 2, axis=1))
    n_bumps = int(rng.integers(3, 9))
    bump = np.zeros(len(u))
    for _ in range(n_bumps):
        c = rng.normal(size=3)
        c /= np.linalg.norm(c)
        width, height = _u(rng, 0.2, 0.5), _u(rng, -0.35, 0.45)
        bump += height * np.exp((u @ c - 1) / width**2)
    radius = radius * np.clip(1 + bump, 0.55, None)
    params = dict(axes=axes.tolist(), bumps=n_bumps)
    return _fit_across([("body", _radial(u, radius, sphere.faces))], rng, params), params


def _plate(rng):
    """A thin plate: a rounded, elliptic or polygonal outline 3-10 mm thick."""
    kind = str(rng.choice(("square", "oval", "hex", "octagon")))
    w, h = 1.0, _u(rng, 0.35, 1.0)
    thickness = _u(rng, 0.003, 0.010)
    mesh = _prism(_section(kind, w, h, 32), 0.0, 1.0)
    params = dict(outline=kind, aspect=h, thickness=thickness)
    across = _u(rng, *_ACROSS)
    mesh.apply_scale([across, across, thickness])
    params["across"] = across
    return _label_by_normal(mesh, "top", "edge", "bottom"), params


def _cuboid(rng):
    """A box of any aspect ratio, cube to stick to slab: the two shorter sides are the longest
    times log-uniform ratios."""
    longest = _u(rng, *_ACROSS)
    ratios = np.exp(rng.uniform(np.log(0.06), 0.0, size=2))
    ext = (round(max(float(longest * ratios[0]), 0.004), 5),
           round(max(float(longest * ratios[1]), 0.004), 5), longest)  # fmt: skip
    parts = _label_by_normal(_box(ext, (0, 0, 0)), "top", "side", "bottom")
    return parts, dict(extents=list(ext), convex=True)


def _wrench(rng):
    """A flat bar with a ring end (a through hole) and an open jaw, lying along x."""
    length, width = _u(rng, 0.06, 0.09), _u(rng, 0.012, 0.02)
    thick = _u(rng, 0.004, 0.007)
    r_out = round(width * _u(rng, 0.8, 1.1), 5)
    r_in = round(r_out * _u(rng, 0.45, 0.65), 5)
    ring = _ring_mesh(r_in, r_out, -thick / 2, thick / 2)
    # the bar's end sits in the middle of the ring's wall (hidden inside it)
    x0 = (r_in + r_out) / 2
    section = _section("flat", width, thick * 0.9)
    bar = _prism(section, 0.0, length - x0 + _OVERLAP)
    bar.apply_transform(_Z_TO_X)
    bar.apply_translation([x0, 0, 0])
    jaw_w, jaw_l = round(width * _u(rng, 1.6, 2.2), 5), _u(rng, 0.015, 0.025)
    gap = round(jaw_w * _u(rng, 0.35, 0.55), 5)
    back = _box((0.006, jaw_w, thick), (length + 0.003, 0, 0))
    prong = (jaw_w - gap) / 2
    jaws = [
        _box((jaw_l, prong, thick * 0.9), (length + 0.006 - _OVERLAP + jaw_l / 2, y, 0))
        for y in (-(gap + prong) / 2, (gap + prong) / 2)
    ]
    params = dict(length=length, width=width, thickness=thick, ring_radius=r_out,
                  hole_radius=r_in, jaw_gap=gap)  # fmt: skip
    parts = [("ring", ring), ("handle", bar), ("jaw", back)] + [("jaw", j) for j in jaws]
    return _within_across(parts, params), params


def _mallet(rng):
    hl, hw = _u(rng, 0.07, 0.10), _u(rng, 0.015, 0.028)
    handle, params = _handle(rng, hl, hw)
    head_r, head_l = _u(rng, 0.015, 0.025), _u(rng, 0.05, 0.08)
    head = _cylinder(head_r, -head_l / 2, head_l / 2)
    head.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [1, 0, 0]))
    head.apply_translation([0, 0, hl + head_r - 0.003])
    params.update(handle_length=hl, head_radius=head_r, head_length=head_l)
    return _within_across(_lay_along_x([("handle", handle), ("head", head)]), params), params


def _brush(rng):
    hl, hw = _u(rng, 0.07, 0.10), _u(rng, 0.012, 0.024)
    handle, params = _handle(rng, hl, hw)
    bw, bt, bl = _u(rng, 0.025, 0.045), _u(rng, 0.010, 0.016), _u(rng, 0.03, 0.05)
    head = _box((bt, bw, bl), (0, 0, hl - _OVERLAP + bl / 2))
    bristle_h = _u(rng, 0.008, 0.015)
    bristles = _box((bristle_h, bw * 0.85, bl * 0.85),
                    (bt / 2 + bristle_h / 2 - _OVERLAP, 0, hl + bl / 2))  # fmt: skip
    params.update(handle_length=hl, head_width=bw, head_length=bl, bristle_height=bristle_h)
    parts = _lay_along_x([("handle", handle), ("head", head), ("bristles", bristles)])
    return _within_across(parts, params), params


def _spoon(rng):
    """A flat handle along x and an oval bowl at +x (a thin revolved shell, stretched)."""
    hl, hw = _u(rng, 0.06, 0.09), _u(rng, 0.008, 0.014)
    ht = _u(rng, 0.003, 0.005)
    r, depth, wall = _u(rng, 0.012, 0.02), _u(rng, 0.006, 0.012), 0.0025
    theta = np.linspace(0, np.pi / 2, 10)
    outer = [(r * np.sin(t), depth - depth * np.cos(t)) for t in theta]
    inner = [((r - wall) * np.sin(t), depth - (depth - wall) * np.cos(t)) for t in theta[::-1]]
    bowl = _revolve(outer + inner, sections=32)
    stretch = _u(rng, 1.2, 1.5)
    bowl.apply_scale([stretch, 1.0, 1.0])
    bowl.apply_translation([hl + r * stretch - 0.004, 0, -depth + ht / 2])
    handle = _prism(_section("flat", hw, ht), 0.0, hl)
    handle.apply_transform(_Z_TO_X)
    params = dict(handle_length=hl, handle_width=hw, bowl_radius=r, bowl_depth=depth,
                  bowl_stretch=stretch)  # fmt: skip
    return _within_across([("handle", handle), ("bowl", bowl)], params), params


def _cup(rng):
    """A tapered tumbler, wider at the rim, open at the top."""
    r0, h = _u(rng, 0.022, 0.035), _u(rng, 0.07, 0.12)
    r1 = round(r0 * _u(rng, 1.05, 1.35), 5)
    wall, floor = _u(rng, 0.0025, 0.004), 0.006
    body = _revolve([(0, 0), (r0, 0), (r1, h), (r1 - wall, h), (r0 - wall, floor), (0, floor)])
    params = dict(bottom_radius=r0, top_radius=r1, height=h, wall=wall)
    return _within_across([("body", body)], params), params


def _jar(rng):
    r, h = _u(rng, 0.025, 0.045), _u(rng, 0.05, 0.10)
    lid_r, lid_h = round(r + _u(rng, 0.001, 0.004), 5), _u(rng, 0.012, 0.02)
    knob_r = _u(rng, 0.006, 0.012)
    body = _cylinder(r, 0, h)
    lid = _cylinder(lid_r, h - _OVERLAP, h + lid_h)
    knob = _superquadric((knob_r, knob_r, knob_r * 0.7), 1.0, 1.0)
    knob.apply_translation([0, 0, h + lid_h + knob_r * 0.7 - 0.002])
    params = dict(radius=r, height=h, lid_radius=lid_r, lid_height=lid_h, knob_radius=knob_r)
    return _within_across([("body", body), ("lid", lid), ("knob", knob)], params), params


def _toy_car(rng):
    length = _u(rng, 0.08, 0.14)
    width, height = round(length * _u(rng, 0.4, 0.55), 5), round(length * _u(rng, 0.15, 0.25), 5)
    wheel_r, wheel_w = round(height * _u(rng, 0.55, 0.8), 5), round(width * _u(rng, 0.15, 0.25), 5)
    z_body = wheel_r * 0.9
    body = _box((length, width, height), (0, 0, z_body + height / 2))
    cab_l, cab_h = round(length * _u(rng, 0.35, 0.6), 5), round(height * _u(rng, 0.6, 1.0), 5)
    cabin = _superquadric((cab_l / 2, width * 0.42, cab_h), 0.4, 0.4)
    cabin.apply_translation([_u(rng, -0.1, 0.1) * length, 0, z_body + height - 0.002])
    wheels = []
    for x in (-0.32 * length, 0.32 * length):
        for y in (-1, 1):
            w = _cylinder(wheel_r, -wheel_w / 2, wheel_w / 2, sections=24)
            w.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [1, 0, 0]))
            w.apply_translation([x, y * (width / 2 - wheel_w / 2 + 0.002), wheel_r])
            wheels.append(("wheel", w))
    params = dict(length=length, width=width, height=height, wheel_radius=wheel_r)
    return _within_across([("body", body), ("cabin", cabin)] + wheels, params), params


def _toy_brick(rng):
    """A building brick: a block with a grid of studs on top."""
    nx, ny = int(rng.integers(2, 5)), int(rng.integers(1, 3))
    pitch = _u(rng, 0.016, 0.03)
    length, width = nx * pitch, ny * pitch
    if length < _ACROSS[0]:  # scale the pitch up to a graspable brick
        pitch = round(pitch * _ACROSS[0] / length, 5)
        length, width = nx * pitch, ny * pitch
    height = round(pitch * _u(rng, 0.6, 1.2), 5)
    block = _box((length, width, height), (0, 0, height / 2))
    stud_r, stud_h = round(pitch * 0.3, 5), round(pitch * 0.18, 5)
    studs: Parts = []
    for i in range(nx):
        for j in range(ny):
            stud = _cylinder(stud_r, height - _OVERLAP, height + stud_h, sections=16)
            stud.apply_translation([(i - (nx - 1) / 2) * pitch, (j - (ny - 1) / 2) * pitch, 0])
            studs.append(("stud", stud))
    params = dict(studs=[nx, ny], pitch=pitch, height=height)
    return _within_across([("block", block)] + studs, params), params


def _dumbbell(rng):
    bar_l, bar_r = _u(rng, 0.04, 0.07), _u(rng, 0.008, 0.014)
    kind = str(rng.choice(("sphere", "cylinder", "hex")))
    wr = _u(rng, 0.016, 0.026)
    wl = _u(rng, 0.015, 0.03)
    bar = _cylinder(bar_r, -bar_l / 2 - _OVERLAP, bar_l / 2 + _OVERLAP)
    weights = []
    for sign in (-1, 1):
        if kind == "sphere":
            w = _superquadric((wr, wr, wr), 1.0, 1.0)
            w.apply_translation([0, 0, sign * (bar_l / 2 + wr - 0.004)])
        else:
            sec = _section("round" if kind == "cylinder" else "hex", 2 * wr, 2 * wr)
            z0 = bar_l / 2
            w = _prism(sec, z0, z0 + wl) if sign > 0 else _prism(sec, -z0 - wl, -z0)
        weights.append(("weight", w))
    params = dict(bar_length=bar_l, bar_radius=bar_r, weight=kind, weight_radius=wr)
    return _within_across(_lay_along_x([("bar", bar)] + weights), params), params


# family → (category, builder)
FAMILIES: dict[str, tuple[str, Builder]] = {
    "bottle": ("bottle", _bottle),
    "mug": ("mug", _mug),
    "bowl": ("bowl", _bowl),
    "can": ("can", _can),
    "cylinder": ("cylinder", _cylinder_family),
    "box": ("box", _box_family),
    "ball": ("ball", _ball),
    "knife": ("knife", _knife),
    "hammer": ("hammer", _hammer),
    "spatula": ("spatula", _spatula),
    "ring": ("ring", _ring),
    "spray_bottle": ("spray bottle", _spray_bottle),
    "flashlight": ("flashlight", _flashlight),
    "screwdriver": ("screwdriver", _screwdriver),
    # the second set (issue 18): appended, so the first 14 keep their order and their draws
    "composite": ("object", _composite),
    "superquadric": ("object", _superquadric_family),
    "blob": ("stone", _blob),
    "plate": ("plate", _plate),
    "cuboid": ("box", _cuboid),
    "wrench": ("wrench", _wrench),
    "mallet": ("mallet", _mallet),
    "brush": ("brush", _brush),
    "spoon": ("spoon", _spoon),
    "cup": ("cup", _cup),
    "jar": ("jar", _jar),
    "toy_car": ("toy car", _toy_car),
    "toy_brick": ("toy brick", _toy_brick),
    "dumbbell": ("dumbbell", _dumbbell),
}

# the families of the first data recipes, in their order: configs/data_default.yaml names them
ORIGINAL_FAMILIES: tuple[str, ...] = (
    "bottle", "mug", "bowl", "can", "cylinder", "box", "ball", "knife", "hammer", "spatula",
    "ring", "spray_bottle", "flashlight", "screwdriver",
)  # fmt: skip


_NUMBERED = re.compile(r"^(.+)-\d+$")


def family_of(object_id: str) -> str:
    """The family of an object id as :func:`generate_object` names them (``mug-00003`` →
    ``mug``); an id without a trailing number is its own family."""
    m = _NUMBERED.match(object_id)
    return m.group(1) if m else object_id


def _assemble(parts: Parts) -> tuple[trimesh.Trimesh, np.ndarray, list[str]]:
    names: list[str] = []
    verts, faces, labels, offset = [], [], [], 0
    for label, mesh in parts:
        per_face = np.broadcast_to(np.asarray(label, dtype=object), (len(mesh.faces),))
        for name in per_face:
            if name not in names:
                names.append(name)
        verts.append(mesh.vertices)
        faces.append(mesh.faces + offset)
        labels.append(np.array([names.index(n) for n in per_face]))
        offset += len(mesh.vertices)
    v = np.vstack(verts)
    v -= (v.min(0) + v.max(0)) / 2  # bounding-box centre at the origin
    # process=False: merging coincident vertices across parts would fuse their surfaces
    mesh = trimesh.Trimesh(v, np.vstack(faces), process=False)
    return mesh, np.concatenate(labels), names


def generate_object(family: str, seed: int) -> ProceduralObject:
    """One object of ``family`` drawn with ``seed``; the same pair always gives the same object."""
    if family not in FAMILIES:
        raise ValueError(f"family: unknown object family {family!r}; known: {', '.join(FAMILIES)}")
    if not isinstance(seed, int | np.integer) or seed < 0:
        raise ValueError(f"seed: must be a non-negative integer, got {seed!r}")
    category, builder = FAMILIES[family]
    # the family name enters the seed so that seed 0 of two families are unrelated draws
    rng = np.random.default_rng([zlib.crc32(family.encode()), int(seed)])
    parts, params = builder(rng)
    mesh, face_parts, names = _assemble(parts)
    params = {"family": family, "seed": int(seed), **params}
    return ProceduralObject(
        mesh=mesh,
        category=category,
        object_id=f"{family}-{int(seed):05d}",
        part_names=names,
        face_parts=face_parts,
        params=params,
        source="procedural",
        scale=1.0,
    )
