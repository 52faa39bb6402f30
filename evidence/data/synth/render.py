"""Rendering of one approach image, in named steps.

Per pixel, the ray through the pixel centre is intersected with the ground plane
(the inverse ground homography, :func:`evidence.data.camera.pixel_ray_matrix`; the
ray geometry is :mod:`evidence.data.synth.rays`).
:func:`render_scene` runs the steps in order:

1. :func:`_shade_half_res` - the smooth layers on a half-resolution grid (block
   centres): terrain (:func:`_shade_ground`: the domain's tiled, mip-mapped texture
   sampled trilinearly, 0.5 m detail noise, the mown airfield strips of
   :func:`_blend_strips`, haze exponential in distance) and the sky
   (:func:`_shade_sky`: gradient with elevation, an optional cloud layer at 1500 m).
2. colour grading (:func:`_grade_matrix`: brightness, tint, saturation, contrast;
   affine, so it is applied to the layers and the runway colours before blending).
3. upsampling to full resolution (``cv2.resize``'s pixel-centre convention matches
   the half grid exactly).
4. :func:`_paint_runways` - every runway of the airport, evaluated per output pixel
   in its own frame: surface, rubber deposits and markings
   (:mod:`evidence.data.synth.markings`), box-filtered over the pixel's ground
   footprint; the target runway's mask by sub-pixel ray casting.
5. :func:`_blend_sky` - the horizon (anti-aliased line ``d_z = 0``, :func:`_sky_alpha`).
6. :func:`_sensor` - blur, sensor noise and the JPEG round trip of the domain.
7. optionally the shared artifact (:mod:`evidence.data.synth.artifact`), after the
   sensor so it is the same pixels in every domain.

With ``concepts=True`` the steps also hand their coverages to a
:class:`~evidence.data.synth.concept_bits.ConceptSink` (the concept map); the image
does not change.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, NamedTuple

import cv2
import numpy as np

from ..camera import Intrinsics, Pose, pixel_ray_matrix
from ..runways import Airport
from .looks import DOMAIN_LOOKS, DomainLook, StyleParams
from .artifact import paint_artifact
from .concept_bits import ConceptSink
from .markings import _box_cov, _marking_coverage, _marking_coverages, _max_coverage, _Marking
from .odd import label_rows
from .rays import (_View, _ground_block, _in_runway_frame, _pixel_centres, _quad_bbox, _rect_corners,
                   _runway_mask)
from .textures import (_CLOUD_TEXEL_M, _DETAIL_TEXEL_M, _TERRAIN_TEXEL_M, _TILE, _cloud_atlas, _detail_atlas,
                       _domain_atlas, _grain, _sample_atlas)

#: half width of the mown airfield strip drawn around every runway, metres
STRIP_HALF_WIDTH_M = 75.0


@dataclass
class Scene:
    """A rendered image with its labels.

    ``image``: (H, W, 3) uint8 RGB. ``rows``: one dict per labelled runway end (target
    first) with keys ``runway``, ``corners`` ((4, 2) float64 TR, TL, BL, BR pixels),
    ``geometry`` (:func:`approach_geometry`), ``runway_in_cone``. ``mask``: (H, W) bool,
    pixels of which some part sees the target runway rectangle (4 x 4 sub-pixel ray
    casting, independent of :func:`project_points`; all False when rendered with
    ``with_mask=False``). ``concepts``: (H, W) uint32 concept bits
    (:mod:`evidence.data.concept_maps`) when rendered with ``concepts=True``, else None.
    """

    image: np.ndarray
    rows: list[dict[str, Any]]
    mask: np.ndarray
    pose: Pose
    band: str = ""
    concepts: np.ndarray | None = None


class _Palette(NamedTuple):
    """Graded runway colours of one image, (3,) float32 RGB in [0, 1] each."""

    asphalt: np.ndarray
    rubbered: np.ndarray
    paint: np.ndarray
    haze: np.ndarray


def render_scene(airport: Airport, target: str, pose: Pose, intr: Intrinsics, style: StyleParams,
                 texture_seed: int = 0, with_mask: bool = True, concepts: bool = False,
                 artifact: np.ndarray | None = None) -> Scene:
    """Render one approach image of ``airport`` towards runway end ``target``.

    ``pose``: camera pose in the airport's ENU frame; ``intr``: intrinsics (image size);
    ``style``: per-image style (:func:`sample_style`); ``texture_seed``: places the
    terrain tile (rotation, offset) - keep it domain-independent for style-only
    differences; ``with_mask``: also compute the target runway mask (tests; costs time);
    ``concepts``: also return the concept bits; ``artifact``: (H, W) bool pixels of the
    shared artifact to paint (:func:`evidence.data.synth.artifact.artifact_mask`), or None.
    Returns a :class:`Scene` (RGB uint8 image, labels, target mask, concept bits).

    Terrain, grass strips, haze and sky are smooth and are shaded on a half-resolution
    grid (block centres) and upsampled; the horizon, the runway surfaces and their
    markings are evaluated per output pixel (the steps: module docstring).
    """
    look = DOMAIN_LOOKS[style.domain]
    view = _View(intr, pose, pixel_ray_matrix(intr, pose).astype(np.float64), pose.position.astype(np.float64))
    inv_vis = np.float32(1.0 / style.visibility_m)
    alpha = _sky_alpha(view)
    sink = None
    if concepts:
        sink = ConceptSink(intr.width, intr.height, view.M, alpha, look.clouds > 0)
    ground, sky = _shade_half_res(view, airport, look, style, inv_vis, texture_seed, sink)
    grade = _grade_matrix(look, style)
    ground = _graded(ground, grade)
    sky = _graded(sky, grade)
    # half-grid sample i sits at full-res coordinate 2i + 1, which is exactly
    # cv2.resize's pixel-centre convention
    ground_f = cv2.resize(ground, (intr.width, intr.height), interpolation=cv2.INTER_LINEAR)
    sky_f = cv2.resize(sky, (intr.width, intr.height), interpolation=cv2.INTER_LINEAR)
    mask = _paint_runways(ground_f, view, airport, target, _runway_palette(look, style, grade), inv_vis, with_mask,
                          sink)
    out = _sensor(_blend_sky(ground_f, sky_f, alpha), look, style)
    if artifact is not None:
        paint_artifact(out, artifact)
    rows = label_rows(airport, target, intr, pose)
    bits = sink.finish(rows[0]["corners"], artifact) if sink is not None else None
    return Scene(out, rows, mask, pose, concepts=bits)


def _shade_half_res(view: _View, airport: Airport, look: DomainLook, style: StyleParams, inv_vis: np.float32,
                    texture_seed: int, sink: ConceptSink | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Ground and sky layers on the half-resolution grid -> two (ceil(H/2), ceil(W/2), 3) float32, ungraded.

    Ground rows above the horizon hold the haze colour and sky rows below it the
    horizon colour: only the rows that see ground (sky) are shaded, plus one row
    each side for the bilinear upsampling.
    """
    f32 = np.float32
    h2, w2 = (view.intr.height + 1) // 2, (view.intr.width + 1) // 2
    u2, v2 = _pixel_centres(w2, h2, step=2)
    m = view.M.astype(np.float32)
    dz2 = m[2, 0] * u2 + (m[2, 1] * v2 + m[2, 2])
    rows = np.nonzero((dz2 < 0).any(axis=1))[0]
    g0 = max(0, int(rows.min()) - 1) if rows.size else h2
    rows = np.nonzero((dz2 > 0).any(axis=1))[0]
    s1 = min(h2, int(rows.max()) + 2) if rows.size else 0
    ground = np.empty((h2, w2, 3), np.float32)
    ground[:g0] = np.array(look.haze, np.float32)
    sky = np.empty((h2, w2, 3), np.float32)
    sky[s1:] = np.array(look.sky_horizon, np.float32)
    # terrain placement: a rotation and an offset of the tile, shared by the clouds and the detail noise
    trng = np.random.default_rng(texture_seed)
    th = trng.uniform(0, 2 * math.pi)
    rot = (f32(math.cos(th)), f32(math.sin(th)))
    off = trng.uniform(0, _TILE * _TERRAIN_TEXEL_M, size=2).astype(np.float32)
    if g0 < h2:
        ground[g0:] = _shade_ground(view, airport, look, style, u2, v2[g0:], g0, rot, off, inv_vis, sink)
    if s1 > 0:
        sky[:s1] = _shade_sky(view, look, m, u2, v2[:s1], dz2[:s1], off, sink)
    return ground, sky


def _footprint_lod(g2: dict[str, np.ndarray]) -> np.ndarray:
    """log2 of the texture footprint (metres) of each half-res pixel of a ground block, (h, w) float32.

    The ground steps of one pixel in u and v span a parallelogram, very elongated at
    grazing angles. Use the minor axis plus a third of the anisotropy (log2 scale):
    sharper than the major axis (which smears the far terrain), with little aliasing
    left after the half-res shading.
    """
    f32 = np.float32
    major2 = np.maximum(g2["eu"] ** 2 + g2["nu"] ** 2, g2["ev"] ** 2 + g2["nv"] ** 2)
    area = np.abs(g2["eu"] * g2["nv"] - g2["ev"] * g2["nu"])
    log_major = f32(0.5) * np.log2(np.maximum(major2, f32(1e-6)))
    log_minor = np.log2(np.maximum(area, f32(1e-6))) - log_major
    return log_minor + f32(0.35) * (log_major - log_minor) + f32(1.0)  # + 1: half-res pixels


def _shade_ground(view: _View, airport: Airport, look: DomainLook, style: StyleParams, u2: np.ndarray,
                  v2: np.ndarray, g0: int, rot: tuple[np.float32, np.float32], off: np.ndarray,
                  inv_vis: np.float32, sink: ConceptSink | None = None) -> np.ndarray:
    """Terrain, detail noise, airfield strips and haze of the half-res rows ``g0:`` -> (h, w, 3) float32.

    ``u2`` (1, w), ``v2`` (h, 1): half-res pixel centres (full-res pixels) of those rows;
    ``rot``: (cos, sin) of the tile rotation; ``off``: (2,) tile offset, metres.
    """
    f32 = np.float32
    ct, st = rot
    g2 = _ground_block(view.M, view.C, u2, v2)
    ge, gn = g2["e"], g2["n"]
    log_fp = _footprint_lod(g2)
    tu = (ct * ge - st * gn + off[0]) * f32(1.0 / _TERRAIN_TEXEL_M)
    tv = (st * ge + ct * gn + off[1]) * f32(1.0 / _TERRAIN_TEXEL_M)
    gr = _sample_atlas(_domain_atlas(style.domain), tu, tv, log_fp - f32(math.log2(_TERRAIN_TEXEL_M) + 0.5))
    gr *= f32(1.0 / 255.0)
    if look.detail > 0:
        det = _sample_atlas(_detail_atlas(), (ge + off[1]) * f32(1.0 / _DETAIL_TEXEL_M),
                            (gn + off[0]) * f32(1.0 / _DETAIL_TEXEL_M),
                            log_fp - f32(math.log2(_DETAIL_TEXEL_M) + 0.5))
        gr *= (f32(1.0) + f32(look.detail) * det)[..., None]
    _blend_strips(gr, g2, view, airport, look, g0, sink)
    fog2 = f32(1.0) - np.exp(-g2["dist"] * inv_vis)
    gr += fog2[..., None] * (np.array(look.haze, np.float32) - gr)
    return gr


def _blend_strips(gr: np.ndarray, g2: dict[str, np.ndarray], view: _View, airport: Airport, look: DomainLook,
                  g0: int, sink: ConceptSink | None = None) -> None:
    """Blend the mown grass strip around every runway (100 m beyond the ends) into ``gr`` in place.

    ``gr`` (h, w, 3) float32 and the ground block ``g2`` cover the half-res rows ``g0:``.
    """
    f32 = np.float32
    strip_col = np.array(look.strip, np.float32)
    for rw in airport.runways:
        L = rw.length_m
        bb = _quad_bbox(view.intr, view.pose, _rect_corners(rw.origin, rw.axis, rw.left, -100.0, L + 100.0,
                                                            -STRIP_HALF_WIDTH_M, STRIP_HALF_WIDTH_M), 4)
        if bb is None:
            continue
        r0, r1 = max(bb[0] // 2, g0) - g0, -(-bb[1] // 2) - g0
        if r0 >= r1:
            continue
        sl = (slice(r0, r1), slice(bb[2] // 2, -(-bb[3] // 2)))
        x, y, sx, sy = _in_runway_frame(rw, *(g2[k][sl] for k in ("e", "n", "eu", "ev", "nu", "nv")))
        hx = np.maximum(sx, f32(0.04))
        hy = np.maximum(sy, f32(0.04))
        cover = _box_cov(x, hx, -100.0, L + 100.0) * _box_cov(y, hy, -STRIP_HALF_WIDTH_M, STRIP_HALF_WIDTH_M)
        if sink is not None:
            sink.strip(slice(sl[0].start + g0, sl[0].stop + g0), sl[1], cover)
        sc = cover * f32(0.6)
        gs = gr[sl]
        gs += sc[..., None] * (strip_col - gs)


def _shade_sky(view: _View, look: DomainLook, m: np.ndarray, u2: np.ndarray, vs: np.ndarray, dz: np.ndarray,
               off: np.ndarray, sink: ConceptSink | None = None) -> np.ndarray:
    """Sky of the half-res rows ``:s1`` -> (h, w, 3) float32: gradient with elevation, clouds 1500 m up.

    ``m``: the ray matrix in float32; ``u2`` (1, w), ``vs`` (h, 1): half-res pixel
    centres; ``dz`` (h, w): the rays' z components; ``off``: (2,) tile offset, metres.
    """
    f32 = np.float32
    C = view.C
    hz = np.array(look.sky_horizon, np.float32)
    dx = m[0, 0] * u2 + (m[0, 1] * vs + m[0, 2])
    dy = m[1, 0] * u2 + (m[1, 1] * vs + m[1, 2])
    dnorm = np.sqrt(dx * dx + dy * dy + dz * dz)
    sin_el = np.clip(dz / dnorm, 0.0, 1.0)
    grad = np.sqrt(np.clip(sin_el * f32(1.0 / 0.45), 0.0, 1.0))[..., None]
    sk = hz + grad * (np.array(look.sky_zenith, np.float32) - hz)
    if look.clouds > 0:
        dzs = np.maximum(dz, f32(2e-3) * dnorm)
        tc = f32(1500.0 - min(float(C[2]), 1400.0)) / dzs
        cu = (f32(C[0]) + tc * dx + off[0]) * f32(1.0 / _CLOUD_TEXEL_M)
        cv_ = (f32(C[1]) + tc * dy + off[1]) * f32(1.0 / _CLOUD_TEXEL_M)
        cfp = f32(2.0) * tc * dnorm / f32(view.intr.fx) / np.maximum(dzs / dnorm, f32(1e-3))
        cl = _sample_atlas(_cloud_atlas(), cu, cv_, np.log2(np.maximum(cfp, f32(1e-3))) - f32(math.log2(_CLOUD_TEXEL_M)))
        fade = np.clip(sin_el * f32(8.0), 0.0, 1.0)
        if sink is not None:
            sink.cloud(vs.shape[0], cl * fade)
        cl *= f32(look.clouds) * fade
        sk += cl[..., None] * (f32(0.97) - sk)
    return sk


def _grade_matrix(look: DomainLook, style: StyleParams) -> np.ndarray:
    """(3, 4) float32 affine colour grade: brightness, tint, saturation, then contrast about 0.5.

    Affine, so it commutes with the convex blends of the later steps: the half-res
    layers and the runway colours are graded before they are blended.
    """
    tint = np.array(style.tint, np.float64) * style.brightness
    cm = np.diag(tint)
    if look.saturation != 1.0:
        grey = np.full((3, 3), 1.0 / 3.0)
        cm = (grey + look.saturation * (np.eye(3) - grey)) @ cm
    cm = look.contrast * cm
    return np.concatenate([cm, np.full((3, 1), 0.5 * (1.0 - look.contrast))], axis=1).astype(np.float32)


def _graded(colours: np.ndarray, grade: np.ndarray) -> np.ndarray:
    """Apply the (3, 4) grade to (..., 3) float32 colours, clipped to [0, 1]."""
    return np.clip(cv2.transform(colours.reshape(-1, 1, 3), grade).reshape(colours.shape), 0.0, 1.0)


def _runway_palette(look: DomainLook, style: StyleParams, grade: np.ndarray) -> _Palette:
    """The graded runway colours of one image (asphalt in the image's tone, rubber 25 % darker)."""
    asphalt = np.array(look.asphalt, np.float32) * np.float32(style.asphalt_tone)
    return _Palette(asphalt=_graded(asphalt, grade), rubbered=_graded(asphalt * np.float32(0.75), grade),
                    paint=_graded(np.array(look.paint, np.float32), grade),
                    haze=_graded(np.array(look.haze, np.float32), grade))


def _paint_runways(ground_f: np.ndarray, view: _View, airport: Airport, target: str, palette: _Palette,
                   inv_vis: np.float32, with_mask: bool, sink: ConceptSink | None = None) -> np.ndarray:
    """Paint every runway of ``airport`` into the full-res ground layer (H, W, 3) float32, in place.

    Returns the target runway's mask, (H, W) bool (all False unless ``with_mask``).
    """
    H, W = view.intr.height, view.intr.width
    u, v = _pixel_centres(W, H)
    mask = np.zeros((H, W), dtype=bool)
    target_phys = airport.ends[target].physical
    for pi, rw in enumerate(airport.runways):
        L, Wd = rw.length_m, rw.width_m
        bb = _quad_bbox(view.intr, view.pose, _rect_corners(rw.origin, rw.axis, rw.left, 0.0, L, -Wd / 2, Wd / 2))
        if bb is None:
            continue
        r0, r1, c0, c1 = bb
        if pi == target_phys and with_mask:
            mask[r0:r1, c0:c1] = _runway_mask(view.M, view.C, rw, r0, r1, c0, c1)
        g = _ground_block(view.M, view.C, u[:, c0:c1], v[r0:r1])
        _paint_runway(ground_f[r0:r1, c0:c1], g, rw, palette, inv_vis,
                      None if sink is None else (sink, r0, c0, pi == target_phys))
    return mask


def _paint_runway(sub: np.ndarray, g: dict[str, np.ndarray], rw, palette: _Palette, inv_vis: np.float32,
                  record: tuple[ConceptSink, int, int, bool] | None = None) -> None:
    """Blend one runway (surface, rubber, markings, haze) into the block ``sub`` (h, w, 3) in place.

    ``g``: the block's ground intersection (:func:`_ground_block`). The runway's
    coverage of each pixel is the box-filtered footprint (half the pixel's ground
    extent each side, at least 2 cm). ``record``: (sink, block row, block column,
    whether this is the target runway) to hand the coverages to the concept map.
    """
    f32 = np.float32
    L, Wd = rw.length_m, rw.width_m
    x, y, sx, sy = _in_runway_frame(rw, g["e"], g["n"], g["eu"], g["ev"], g["nu"], g["nv"])
    below = g["dz"] < 0
    hx = np.maximum(f32(0.5) * sx, f32(0.02))
    hy = np.maximum(f32(0.5) * sy, f32(0.02))
    rc = _box_cov(x, hx, 0.0, L) * _box_cov(y, hy, -Wd / 2, Wd / 2) * below
    idx = np.nonzero(rc > 0)
    if not idx[0].size:
        return
    xi, yi, hxi, hyi = x[idx], y[idx], hx[idx], hy[idx]
    # rubber deposits darken the touchdown zones of both ends
    xf = np.minimum(xi, f32(L) - xi)
    rubber = _box_cov(xf, hxi, 250.0, 900.0) * _box_cov(yi, hyi, -0.3 * Wd, 0.3 * Wd)
    surf = palette.asphalt[None, :] + rubber[:, None] * (palette.rubbered - palette.asphalt)
    mk = _Marking(L, Wd, tuple(rw.ends))
    if record is None:
        pc = _marking_coverage(xi, yi, hxi, hyi, mk)
    else:
        marks = _marking_coverages(xi, yi, hxi, hyi, mk)
        pc = _max_coverage(marks)
        sink, r0, c0, is_target = record
        sink.runway(r0, c0, idx, rc[idx], is_target, rubber, marks)
    surf += pc[:, None] * (palette.paint - surf)
    fog = f32(1.0) - np.exp(-g["dist"][idx] * inv_vis)
    surf += fog[:, None] * (palette.haze - surf)
    gi = sub[idx]
    sub[idx] = gi + rc[idx][:, None] * (surf - gi)


def _sky_alpha(view: _View) -> np.ndarray:
    """(H, W) float32 sky coverage: signed pixel distance from the horizon line ``d_z = 0``, anti-aliased."""
    f32 = np.float32
    M = view.M
    u, v = _pixel_centres(view.intr.width, view.intr.height)
    gz = math.hypot(M[2, 0], M[2, 1])
    dz_full = f32(M[2, 0] / gz) * u + (f32(M[2, 1] / gz) * v + f32(M[2, 2] / gz))
    return np.clip(dz_full + f32(0.5), 0.0, 1.0)


def _blend_sky(ground_f: np.ndarray, sky_f: np.ndarray, sky_alpha: np.ndarray) -> np.ndarray:
    """Blend the full-res sky (H, W, 3) over the ground layer in place (rows that see sky) and return it."""
    img = ground_f
    rows = np.nonzero((sky_alpha > 0).any(axis=1))[0]
    if rows.size:
        rs = slice(0, int(rows.max()) + 1)
        img[rs] = cv2.blendLinear(ground_f[rs], sky_f[rs], np.float32(1.0) - sky_alpha[rs], sky_alpha[rs])
    return img


def _sensor(img: np.ndarray, look: DomainLook, style: StyleParams) -> np.ndarray:
    """(H, W, 3) float32 in [0, 1] -> uint8 RGB after the domain's blur, sensor noise and JPEG round trip."""
    H, W = img.shape[:2]
    out = cv2.convertScaleAbs(img, alpha=255.0)  # saturating cast; img is in [0, 1]
    if style.blur_sigma > 0:
        out = cv2.GaussianBlur(out, (0, 0), style.blur_sigma)
    if look.sensor_noise > 0:
        gy, gx = style.grain_offset
        pos, neg = _grain(look.sensor_noise)
        if gy + H > pos.shape[0] or gx + W > pos.shape[1]:
            reps = ((0, gy + H), (0, gx + W), (0, 0))
            pos, neg = np.pad(pos, reps, mode="wrap"), np.pad(neg, reps, mode="wrap")
        # signed noise as two saturating uint8 operations
        out = cv2.subtract(cv2.add(out, pos[gy:gy + H, gx:gx + W]), neg[gy:gy + H, gx:gx + W])
    if style.jpeg_quality is not None:
        ok, buf = cv2.imencode(".jpg", cv2.cvtColor(out, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, style.jpeg_quality])
        if not ok:  # pragma: no cover - cv2 failure
            raise RuntimeError("JPEG encoding failed")
        out = cv2.cvtColor(cv2.imdecode(buf, cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
    return out
