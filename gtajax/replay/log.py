"""What a replay's entities hold: the rerun calls for the kitchen, an episode's statics, each
step and the summaries, and the colours they use.

One subtree per episode, on the ``step`` timeline; step 0 is the first observation, step ``t``
the one after the ``t``-th action::

    /                               AnnotationContext naming every class (ALL_CLASSES), static
    kitchen/voxels                  surface voxels (an empty 6-neighbour; no ceiling) as Boxes3D,
                                    runs of one material merged, coloured by material, static
    kitchen/navigable               the navigable cell centres, static
    summary                         TextDocument: a table of all episodes, static
    episode_<i>/objects             the placed objects' boxes (labels), static
    episode_<i>/objects/target      the target's box, enlarged and highlighted, static
    episode_<i>/success_cells       cells from which the scripted oracle may succeed, static
    episode_<i>/camera              Transform3D per step (Pinhole static: it never changes)
    episode_<i>/camera/rgb          EncodedImage (JPEG) per step
    episode_<i>/camera/depth        DepthImage (float16 metres, meter=1.0) per step
    episode_<i>/camera/classes      SegmentationImage per step
    episode_<i>/feedback/mask       segmentation/noisy: SegmentationImage (1 = target, shown by
                                    the teacher), per step; zeros without an answered Ask
    episode_<i>/feedback/value      binary: Scalars (−1 / 0 / 1) per step
    episode_<i>/feedback/sentence   language: TextLog per step
    episode_<i>/trajectory          LineStrips3D of the cells visited, at step 0 and at every
                                    step that moved the agent (the viewer holds the latest)
    episode_<i>/phi                 Points3D of the slots P_s (positions static); colours per
                                    step from Φ through ``phi_colours`` (dark blue 0 → yellow 1)
    episode_<i>/lambda              Scalars λ per step (λ₀ at step 0)
    episode_<i>/dlambda             Scalars Δλ per action
    episode_<i>/actions             TextLog per action: ``<t> <Action>``; Asks add their kinds
                                    (``[consecutive, vapid, insignificant]``) at level WARN
    episode_<i>/summary             TextDocument at the final step (success, SPL, Asks …)
"""

from __future__ import annotations

import math

import numpy as np
import rerun as rr

from gtajax.env.core import ACTION_NAMES
from gtajax.render import camera
from gtajax.replay.episode import StepRecord
from gtajax.replay.geometry import placed_objects
from gtajax.replay.surface import surface_boxes
from gtajax.world.materials import BUILTIN_MATERIALS
from gtajax.world.objects import ALL_CLASSES, CATEGORIES, OBJECT_CLASS_BASE

JPEG_QUALITY = 85
FLOOR_Y = 0.03  # trajectory / cell markers just above the floor

# Φ colour ramp: (value, RGB) stops, linear in between; 0 = ruled out, 1 = untouched.
PHI_RAMP = np.array([[0.0, 30, 30, 90], [0.25, 60, 80, 170], [0.5, 40, 160, 160], [0.75, 120, 200, 60],
                     [1.0, 250, 230, 30]], np.float64)
OBJECT_CLASS_RGB = ((220, 40, 40), (60, 120, 255), (170, 110, 50), (60, 220, 120), (255, 210, 0), (255, 80, 200),
                    (255, 140, 0))


def phi_colours(phi) -> np.ndarray:
    """uint8 [S, 3]: the colour of each Φ value (clipped to [0, 1]) on ``PHI_RAMP``."""
    v = np.clip(np.asarray(phi, np.float64), 0.0, 1.0)
    rgb = np.stack([np.interp(v, PHI_RAMP[:, 0], PHI_RAMP[:, c]) for c in (1, 2, 3)], axis=-1)
    return np.round(rgb).astype(np.uint8)


def class_descriptions():
    """(id, label, colour) of every class of ALL_CLASSES: static classes in their base material's
    colour, objects in bright distinct colours."""
    out = []
    for i, name in enumerate(ALL_CLASSES):
        if i < OBJECT_CLASS_BASE:
            rgb = BUILTIN_MATERIALS[name].rgb if name in BUILTIN_MATERIALS else (128, 128, 128)
        else:
            rgb = OBJECT_CLASS_RGB[(i - OBJECT_CLASS_BASE) % len(OBJECT_CLASS_RGB)]
        out.append((i, name, tuple(int(c) for c in rgb)))
    return out


def _rotation(yaw: int, pitch: int) -> np.ndarray:
    """3×3 whose columns are the camera's (right, up, forward) in world coordinates (RUF)."""
    r, up, f = camera.camera_basis(yaw, pitch)
    return np.stack([r, up, f], axis=1).astype(np.float32)


def log_kitchen(rec, scene) -> None:
    rec.log("/", rr.ViewCoordinates.LEFT_HAND_Y_UP, static=True)  # AI2-THOR: y up, facing +z right is +x
    rec.log("/", rr.AnnotationContext(class_descriptions()), static=True)
    vox = scene.kitchen.voxels
    mins, sizes, mat = surface_boxes(vox)
    rec.log("kitchen/voxels", rr.Boxes3D(mins=mins, sizes=sizes, colors=np.asarray(vox.rgb)[mat], fill_mode="solid"),
            static=True)
    nav = np.c_[scene.cams[:, 0], np.full(len(scene.cams), FLOOR_Y), scene.cams[:, 2]]
    rec.log("kitchen/navigable", rr.Points3D(nav, radii=0.02, colors=(150, 150, 150)), static=True)


def log_episode_static(rec, prefix: str, scene, env, state) -> None:
    target = int(state.target)
    lo, hi, _, rgb = placed_objects(scene, state.placement)
    rgb = rgb.astype(np.uint8)
    labels = [c + (" (target)" if i == target else "") for i, c in enumerate(CATEGORIES)]
    rec.log(f"{prefix}/objects", rr.Boxes3D(mins=lo, sizes=hi - lo, colors=rgb, labels=labels, fill_mode="solid"),
            static=True)
    pad = 0.03
    rec.log(f"{prefix}/objects/target",
            rr.Boxes3D(mins=lo[target:target + 1] - pad, sizes=hi[target:target + 1] - lo[target:target + 1] + 2 * pad,
                       colors=(255, 230, 0), radii=0.01, labels=[f"target: {CATEGORIES[target]}"]), static=True)
    slot = int(state.placement.slot[target])
    sc = scene.cams[scene.success_by_category[target][:, slot]]
    if len(sc):
        rec.log(f"{prefix}/success_cells",
                rr.Points3D(np.c_[sc[:, 0], np.full(len(sc), FLOOR_Y), sc[:, 2]], radii=0.05, colors=(80, 220, 80)),
                static=True)
    n = env.resolution
    focal = (n / 2) / math.tan(math.radians(camera.FOV_DEG / 2))
    rec.log(f"{prefix}/camera", rr.Pinhole(focal_length=focal, width=n, height=n, camera_xyz=rr.ViewCoordinates.RUF,
                                           image_plane_distance=0.3), static=True)
    feedback_classes = [(0, "nothing", (0, 0, 0)), (1, "target (teacher)", (255, 230, 0))]
    rec.log(f"{prefix}/feedback", rr.AnnotationContext(feedback_classes), static=True)
    rec.log(f"{prefix}/phi", rr.Points3D.from_fields(positions=np.asarray(scene.slots) + [0.0, 0.04, 0.0], radii=0.04),
            static=True)


def ask_kinds(info) -> list[str]:
    return [k for k in ("consecutive", "vapid", "insignificant") if bool(info[f"ask_{k}"])]


def log_step(rec, prefix: str, r: StepRecord, scene, trajectory: list) -> None:
    """One step's entities; ``trajectory`` (the cells visited so far) grows where the agent moved."""
    rec.set_time("step", sequence=r.t)
    rec.log(f"{prefix}/camera", rr.Transform3D(translation=scene.cams[r.cell], mat3x3=_rotation(r.yaw, r.pitch)))
    rec.log(f"{prefix}/camera/rgb", rr.Image(np.ascontiguousarray(r.rgb)).compress(jpeg_quality=JPEG_QUALITY))
    rec.log(f"{prefix}/camera/depth", rr.DepthImage(np.asarray(r.depth, np.float16), meter=1.0))
    rec.log(f"{prefix}/camera/classes", rr.SegmentationImage(np.asarray(r.classes, np.uint8)))
    if isinstance(r.feedback, np.ndarray):
        rec.log(f"{prefix}/feedback/mask", rr.SegmentationImage(r.feedback))
    elif isinstance(r.feedback, float):
        rec.log(f"{prefix}/feedback/value", rr.Scalars(r.feedback))
    elif isinstance(r.feedback, str):
        rec.log(f"{prefix}/feedback/sentence", rr.TextLog(r.feedback))
    if r.t == 0 or r.moved:
        c = scene.cams[r.cell]
        trajectory.append((float(c[0]), FLOOR_Y, float(c[2])))
        rec.log(f"{prefix}/trajectory", rr.LineStrips3D([trajectory], radii=0.015, colors=(255, 120, 0)))
    rec.log(f"{prefix}/phi", rr.Points3D.from_fields(colors=phi_colours(r.phi)))
    rec.log(f"{prefix}/lambda", rr.Scalars(r.lam))
    if r.info is not None:
        i = r.info
        rec.log(f"{prefix}/dlambda", rr.Scalars(float(i["dlambda"])))
        text = f"{r.t} {ACTION_NAMES[r.action] if 0 <= r.action < len(ACTION_NAMES) else f'invalid({r.action})'}"
        level = rr.TextLogLevel.INFO
        if bool(i["asked"]):
            kinds = ask_kinds(i)
            text += f" [{', '.join(kinds)}]" if kinds else " [informative]"
            level = rr.TextLogLevel.WARN if kinds else rr.TextLogLevel.INFO
        text += f" Δλ={float(i['dlambda']):.2f} λ={r.lam:.2f}"
        rec.log(f"{prefix}/actions", rr.TextLog(text, level=level))


def summary_markdown(rows: list[dict], title: str) -> str:
    """A markdown table of summary rows (one per episode), under ``# title``."""
    keys = list(rows[0]) if rows else []
    lines = [f"# {title}", "", "| episode | " + " | ".join(keys) + " |", "|" + " --- |" * (len(keys) + 1)]
    for i, r in enumerate(rows):
        cells = [f"{v:.3f}" if isinstance(v, float) else str(v) for v in r.values()]
        lines.append(f"| {i} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def log_episode_end(rec, prefix: str, s: dict, kitchen: str) -> None:
    """At the final step: the episode's summary (``record.episode_summary``) and its end line."""
    rec.log(f"{prefix}/summary", rr.TextDocument(summary_markdown([s], f"{prefix} ({kitchen})"),
                                                 media_type=rr.MediaType.MARKDOWN))
    rec.log(f"{prefix}/actions", rr.TextLog(
        f"end: success={s['success']} SPL={s['spl']:.3f} asks={s['asks']} "
        f"(consecutive {s['consecutive_asks']}, vapid {s['vapid_asks']}, "
        f"insignificant {s['insignificant_asks']})", level=rr.TextLogLevel.INFO))


def log_summary(rec, rows: list[dict], title: str) -> None:
    """The static table of every episode."""
    rec.log("summary", rr.TextDocument(summary_markdown(rows, title), media_type=rr.MediaType.MARKDOWN), static=True)
