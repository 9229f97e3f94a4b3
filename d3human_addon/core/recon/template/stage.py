"""Stage 1: decoupled template reconstruction, as a `job.Stage`.

Per step: marching tets on the clothed field -> hmSDF on the surface -> LBS of the canonical
surface to a random batch of frames with the (refined) motion -> rasterization -> losses
(silhouette, RGB vs albedo, normals, hmSDF labels, eikonal, hole terms, motion prior) ->
one Adam step on the field and the motion residuals. On a long clip the batches come from a
subset of diverse frames (`template_frames`), and `motion_steps` more steps then fit the
motion of every frame under the held template. `finish` extracts the clothing and the
completed body and writes the result folder (see extract.py and outputs.py).
"""

from __future__ import annotations

import hashlib
import time
from functools import partial
from pathlib import Path

import numpy as np
import torch

from ...body.lbs import linear_blend_skinning, sparse_skin_weights
from ...body.skin_transfer import transfer_skin_weights
from ...errors import OptimizationError
from ...geometry.mesh import signed_volume
from ...geometry.sdf import MeshSDF
from ...geometry.tetgrid import TetGrid, build_band_grid
from ...render.shading import rasterize_mesh, vertex_normals
from ...spacing import evenly_spaced
from ...tasks import Event
from ..shared.flow import FlowTargets, flow_loss, rendered_motion
from ..shared.frames import diverse_frames, frame_schedule, pose_view_features
from ..shared.optimized import OptimizedStage
from ..shared.pose import MotionRefiner, knot_spacing, refined_bones, write_motion
from ..shared.reports import LossHistory, stage_timings, write_loss_curves
from ..shared.targets import SequenceInput
from . import losses as L
from .extract import FittedBody, extract_templates
from .field import SKIN_TOP_K, ClothedField, silhouette
from .hull import dilate_masks, silhouette_hull, view_coverage
from .outputs import (Rig, RunRecord, write_frames, write_overlays, write_template_record,
                      write_templates)
from .settings import TemplateSettings

LOSS_NAMES = ("total", "mask", "rgb", "normal", "hmsdf", "flow", "eikonal", "hole_opening",
              "hole_regularization", "pose_prior", "skin")
# Share of projected body-model vertices that must land on the person masks (all frames).
MIN_MASK_AGREEMENT = 0.5
MASK_CHECK_FRAMES = 32  # evenly spaced frames checked


class TemplateStage(OptimizedStage):
    """The template stage over one sequence (Stage protocol of job.py).

    Args:
        data: the run's SequenceInput (validated sequence, shared targets, body model).
        settings: TemplateSettings (a profile plus overrides).
        cache_dir: d3human's cache folder (the grids go in its tetgrids/); None: the
            default of `build_band_grid`.
    """

    name = "template"

    def __init__(self, data: SequenceInput, settings: TemplateSettings, cache_dir=None):
        started = time.perf_counter()
        self.settings = settings
        self.device = data.device
        self.seq = data.seq
        self.cache_dir = cache_dir
        self.total_steps = settings.steps + settings.motion_steps
        torch.manual_seed(settings.seed)
        self.generator = torch.Generator().manual_seed(settings.seed)
        self.targets = data.targets(settings.resolution)
        self.flows = (FlowTargets(self.targets.image, self.targets.frames, self.device)
                      if settings.weights.flow > 0 else None)
        self.use_normals = settings.weights.normal > 0 and self.targets.has_normals
        self.body = data.body()
        self.motion = data.motion
        params = self.body.params_from_motion(self.motion, str(data.motion_path))
        refine = settings.refine
        self.refiner = MotionRefiner(self.body, params, refined_bones(self.body, refine),
                                     refine.pose, refine.translation, refine.shape,
                                     knot_spacing(refine.knots_per_second, self.seq.fps),
                                     refine.frame_prior)
        self._check_masks_and_camera()
        self.template_frames = self._choose_template_frames()
        self.motion_schedule = frame_schedule(self.targets.frames, settings.motion_steps,
                                              settings.frames_per_step, settings.seed)
        self._held_surface = None
        self.grid, skin = self._build_grid(params["shape"])
        self.field = ClothedField(self.grid, skin, settings.grid.max_offset,
                                  settings.optim.hmsdf_clamp).to(self.device)
        self.gradient_op = L.tet_gradient_operator(self.grid)
        self.optimizer = torch.optim.Adam(self._param_groups())
        self.lr_factor = 1.0
        self.losses = LossHistory(LOSS_NAMES)
        self.timings = {"setup_s": time.perf_counter() - started, "optimize_s": 0.0}

    # ---- set-up ----------------------------------------------------------------------------
    def _build_grid(self, shape: torch.Tensor):
        g = self.settings.grid
        verts, _ = self.body.canonical(shape)
        verts = verts.detach().cpu().numpy()
        faces = self.body.shell_faces().cpu().numpy()
        weights = self.body.skinning_weights().detach().cpu()
        self.body_sdf = MeshSDF(verts, faces)
        band = g.margin + 2 * g.cell
        pad = band + g.hull_reach
        key = hashlib.sha256(np.ascontiguousarray(verts, np.float32).tobytes()
                             + faces.tobytes()).hexdigest()
        grow, self.started_inside, self.loose_share = None, 0, 0.0
        if g.hull_reach > 0:
            skin_idx, skin_w = sparse_skin_weights(weights, SKIN_TOP_K)

            def grow(points, _clamped_sdf):
                return self._in_hull(points, verts, skin_idx, skin_w)

        # Sampled clamped to the band (most of a lattice is far from the body); the grown
        # vertices get their exact distance below.
        grid = build_band_grid(lambda p: self.body_sdf(p, band=band), verts.min(0) - pad,
                               verts.max(0) + pad, g.cell, g.margin,
                               cache_dir=None if self.cache_dir is None
                               else Path(self.cache_dir) / "tetgrids",
                               cache_key=f"{self.body.name}-bodysdf-{key}", grow=grow)
        if g.hull_reach > 0:
            # The exact distance, so that the surface grows into the room a cell at a time
            # (a clamped value would hold it back for as many steps as it is too large).
            far = grid.sdf > g.margin
            sdf = grid.sdf.clone()
            sdf[far] = torch.as_tensor(self.body_sdf(grid.verts[far].numpy(), band=pad),
                                       dtype=sdf.dtype)
            if g.hull_init and self._view_coverage() >= g.hull_init_coverage:
                sdf = self._hull_start(grid, sdf, band, verts, faces, skin_idx, skin_w)
            grid = TetGrid(grid.verts, grid.tets, grid.edges, grid.tet_edges, grid.cell, sdf)
        # How much room the masks added: vertices beyond every band tet's corners.
        self.grid_stats = {"tet_vertices": grid.num_verts, "tets": grid.num_tets,
                           "hull_vertices": int((grid.sdf > band).sum()),
                           "loose_share": round(self.loose_share, 4),
                           "started_inside": self.started_inside}
        # Nearest body point, unsmoothed: the grid is a volume, not a surface to smooth over.
        skin = transfer_skin_weights(grid.verts, None, verts, faces, weights, smoothing=0)
        return grid.to(self.device), skin.to(self.device)

    @torch.no_grad()
    def _choose_template_frames(self) -> torch.Tensor | None:
        """(K,) int64 frames the template steps draw from: `template_frames` diverse poses
        and views of the input motion when the clip has more; None: every frame."""
        k, n = self.settings.template_frames, self.targets.frames
        if k <= 0 or k >= n:
            return None
        features = pose_view_features(self.refiner.all_bone_transforms().cpu(),
                                      self.targets.camera.world_to_camera.detach().cpu(),
                                      self.refiner.bone_idx)
        return torch.from_numpy(diverse_frames(features, k))

    def _view_coverage(self) -> float:
        """hull.view_coverage of the input motion's root and the cameras, every frame."""
        frames = torch.arange(self.targets.frames, device=self.device)
        root = self.refiner.bone_transforms(frames)[:, 0].detach().cpu()
        return view_coverage(root, self.targets.camera.world_to_camera.detach().cpu())

    def _hull_start(self, grid, sdf: torch.Tensor, band: float, verts, faces, skin_idx,
                    skin_w) -> torch.Tensor:
        """The initial SDF with the masks' hull filled: grid vertices farther than
        `hull_init_clearance` from the body that the hull holds (undilated masks) start just
        inside the surface, so loose clothing starts where the silhouettes put it instead of
        growing out of the legs (which leaves webbing between them that the masks cannot tell
        from the clothing in front). Only for loose clothing: when the hull beyond the band
        (a lattice cell per vertex) holds at least `hull_init_room` of the body model's volume
        (`loose_share`); else `sdf` as it is."""
        from ...geometry.completion import boundary_vertices

        g = self.settings.grid
        outside = torch.nonzero(sdf > g.hull_init_clearance).reshape(-1)
        outside = outside[~boundary_vertices(grid)[outside]]
        held = torch.from_numpy(self._in_hull(grid.verts[outside].numpy(), verts, skin_idx,
                                              skin_w, dilate=0))
        beyond_band = int((held & (sdf[outside] > band)).sum())
        self.loose_share = beyond_band * g.cell ** 3 / max(float(signed_volume(verts, faces)),
                                                           1e-9)
        if self.loose_share < g.hull_init_room:
            return sdf
        sdf = sdf.clone()
        sdf[outside[held]] = -0.5 * g.cell
        self.started_inside = int(held.sum())
        return sdf

    @torch.no_grad()
    def _in_hull(self, points: np.ndarray, verts: np.ndarray, skin_idx: torch.Tensor,
                 skin_w: torch.Tensor, dilate: int | None = None) -> np.ndarray:
        """hull.silhouette_hull of the canonical lattice `points` within `hull_reach` of the
        band, under the input motion (no residuals yet), each skinned like its nearest body
        vertex (the vote tolerates the difference to the nearest surface point), on up to
        `hull_frames` evenly spaced frames."""
        from scipy.spatial import cKDTree

        g = self.settings.grid
        reach = g.margin + g.hull_reach
        distance, nearest = cKDTree(verts).query(points, distance_upper_bound=reach)
        near = distance <= reach
        keep = np.zeros(len(points), dtype=bool)
        if not near.any():
            return keep
        n = self.targets.frames
        frames = torch.from_numpy(evenly_spaced(n, g.hull_frames)).to(self.device)
        nearest = torch.from_numpy(nearest[near])
        inside = dilate_masks(self.targets.person(frames).cpu(),
                              g.hull_dilate if dilate is None else dilate)
        keep[near] = silhouette_hull(torch.from_numpy(points[near]), skin_idx[nearest],
                                     skin_w[nearest],
                                     self.refiner.bone_transforms(frames).cpu(),
                                     self.targets.camera[frames].to("cpu"), inside,
                                     g.hull_vote)
        return keep

    def _param_groups(self) -> list[dict]:
        """Adam groups; each decays over its own horizon: the field's over the template
        steps, the motion's over those and the motion steps."""
        o, s = self.settings.optim, self.settings
        field, motion = s.steps, s.steps + s.motion_steps
        groups = [(self.field.sdf, o.lr_sdf, field), (self.field.offset_raw, o.lr_offset, field),
                  (self.field.hmsdf, o.lr_hmsdf, field),
                  (self.field.albedo_raw, o.lr_albedo, field),
                  *((p, o.lr_pose, motion) for p in self.refiner.rotation_parameters()),
                  *((p, o.lr_translation, motion)
                    for p in self.refiner.translation_parameters()),
                  (self.refiner.shape_delta, o.lr_shape, field)]
        return [{"params": [p], "lr": lr, "base_lr": lr, "horizon": horizon}
                for p, lr, horizon in groups if p.requires_grad and lr > 0]

    @torch.no_grad()
    def _check_masks_and_camera(self) -> None:
        """Refuse to start when the input body does not project onto the person masks."""
        n = self.targets.frames
        frames = torch.from_numpy(evenly_spaced(n, MASK_CHECK_FRAMES))
        transforms = self.refiner.bone_transforms(frames)
        canon, _ = self.body.canonical(self.refiner.shape())
        posed = self.body.skin(canon, self.body.skinning_weights(), transforms)
        pixels = self.targets.camera[frames.to(self.device)].world_to_pixels(posed)  # (N, V, 2)
        H, W = self.targets.size
        u = pixels[..., 0].round().long()
        v = pixels[..., 1].round().long()
        inside = (u >= 0) & (u < W) & (v >= 0) & (v < H)
        hit = torch.zeros_like(inside)
        person = self.targets.person(frames)
        n_idx = torch.arange(len(frames))[:, None].expand_as(u)
        hit[inside] = person[n_idx[inside], v[inside], u[inside]] > 0.5
        agreement = float(hit.float().mean())
        if agreement < MIN_MASK_AGREEMENT:
            raise OptimizationError(
                f"only {agreement:.0%} of the body model, posed with motion.npz and projected "
                f"with camera.json, lands on the person masks of {self.seq.path}; the masks and "
                f"the camera (or motion) do not agree (check the camera convention, a flipped "
                f"image axis, or the frame order)")

    # ---- one step --------------------------------------------------------------------------
    def _set_learning_rates(self, index: int) -> None:
        for group in self.optimizer.param_groups:
            progress = min(index / max(group["horizon"], 1), 1.0)
            group["lr"] = (group["base_lr"] * self.settings.optim.lr_decay ** progress
                           * self.lr_factor)

    def step(self, index: int) -> dict[str, float]:
        started = time.perf_counter()
        self._set_learning_rates(index)
        s = self.settings
        if index >= s.steps:
            # A step of the motion alone, under the template as the template steps left it
            # (extracted once, no gradient into the field).
            if self._held_surface is None:
                with torch.no_grad():
                    self._held_surface = self.field.surface()
            return self._fit(self._held_surface, self.motion_schedule[index - s.steps], index,
                             started, field_terms=False)
        pool = self.targets.frames if self.template_frames is None else len(self.template_frames)
        frames = torch.randperm(pool, generator=self.generator)[:min(s.frames_per_step, pool)]
        if self.template_frames is not None:
            frames = self.template_frames[frames]
        surf = self.field.surface()
        if surf.faces.shape[0] == 0:
            raise OptimizationError(
                f"the clothed surface vanished at step {index}: the silhouettes pulled it "
                f"away everywhere; the person masks and the camera most likely disagree "
                f"(check camera.json against the masks of {self.seq.path})")
        return self._fit(surf, frames, index, started)

    def _fit(self, surf, frames: torch.Tensor, index: int, started: float,
             field_terms: bool = True) -> dict[str, float]:
        """Pose `surf` to `frames`, render, and take one Adam step on the losses."""
        posed = linear_blend_skinning(surf.verts, surf.skin_w,
                                      self.refiner.bone_transforms(frames.to(self.device)),
                                      surf.skin_idx)
        images = self._render(surf, posed, frames)
        terms = self._losses(surf, images, frames, index, field_terms)
        w = self.settings.weights
        if w.flow > 0:
            terms["flow"] = self._flow_loss(surf, posed, images["frags"], frames)
        total = sum(getattr(w, k) * v for k, v in terms.items())
        return self._take_step(total, terms, started)

    def _render(self, surf, posed: torch.Tensor, frames: torch.Tensor) -> dict:
        camera = self.targets.camera[frames.to(self.device)]
        frags = rasterize_mesh(camera, posed, surf.faces)
        b = posed.shape[0]
        channels = [surf.hm[None, :, None].expand(b, -1, 1), surf.albedo[None].expand(b, -1, 3)]
        if self.use_normals:
            rotation = camera.world_to_camera[:, :3, :3].to(posed.dtype)
            channels.append(vertex_normals(posed, surf.faces) @ rotation.transpose(1, 2))
        attr = frags.rasterizer.interpolate(torch.cat(channels, -1).contiguous(), frags.rast,
                                            frags.faces)
        covered = frags.mask
        visible_faces = frags.rast[..., 3].detach().long().reshape(-1)
        return {"frags": frags, "covered": covered, "silhouette": silhouette(frags),
                "hm": attr[..., 0], "albedo": attr[..., 1:4],
                "normals": attr[..., 4:7] if self.use_normals else None,
                "visible_faces": torch.unique(visible_faces[visible_faces > 0]) - 1}

    def _flow_loss(self, surf, posed: torch.Tensor, frags, frames: torch.Tensor) -> torch.Tensor:
        """`flow_loss` on the person: the image motion of the surface each pixel shows, from
        its frame to the next (the template posed in both frames with the refined motion,
        projected, interpolated over this frame's rasterization), against the input's
        optical flow, on covered pixels of the person; the clip's last frame has no pair."""
        f = frames.to(self.device)
        following, has_next = self.flows.following(f)
        posed_next = linear_blend_skinning(surf.verts, surf.skin_w,
                                           self.refiner.bone_transforms(following), surf.skin_idx)
        predicted = rendered_motion(frags, self.targets.camera, f, following, posed, posed_next)
        mask = frags.mask & (self.targets.person(f) > 0.5) & has_next[:, None, None]
        return flow_loss(predicted, self.flows(f), mask)

    def _losses(self, surf, images: dict, frames: torch.Tensor, index: int,
                field_terms: bool = True) -> dict:
        """The step's loss terms; without `field_terms` only those of the images and the
        motion prior (the field's own regularisers are constant under a held template)."""
        w, o = self.settings.weights, self.settings.optim
        f = frames.to(self.device)
        t = self.targets.batch(f)
        person = t["person"]
        covered = images["covered"]
        if not bool(covered.any()):
            raise OptimizationError(
                f"the clothed surface projects outside the images of frames {f.tolist()} at "
                f"step {index}; the camera and the motion do not agree with the masks")
        terms = {"mask": L.mask_loss(images["silhouette"], person)}
        if w.rgb > 0:
            terms["rgb"] = L.rgb_loss(images["albedo"], t["image"], covered & (person > 0.5))
        if w.normal > 0 and images["normals"] is not None:
            terms["normal"] = L.normal_loss(images["normals"], t["normals"],
                                            covered & t["normal_valid"])
        if w.eikonal > 0 and field_terms:
            terms["eikonal"] = L.eikonal_loss(self.field.sdf, self.grid, self.gradient_op)
        if index >= o.hmsdf_start * self.settings.steps:
            if w.hmsdf > 0:
                terms["hmsdf"] = L.hmsdf_label_loss(images["hm"], t["labels"], covered,
                                                    o.hmsdf_clamp, int(w.hmsdf_band))
            if w.hole_opening > 0 and field_terms:
                terms["hole_opening"] = L.hole_opening_loss(surf.hm, w.hole_opening_margin)
            if w.hole_regularization > 0 and field_terms:
                visible = torch.zeros(surf.verts.shape[0], dtype=torch.bool, device=self.device)
                visible[surf.faces[images["visible_faces"]].reshape(-1)] = True
                terms["hole_regularization"] = L.hole_regularization_loss(surf.hm, visible,
                                                                          w.hole_epsilon)
        if w.pose_prior > 0:
            terms["pose_prior"] = self.refiner.prior()
        if w.skin > 0 and field_terms:
            # The body model at the input's shape (with refine.shape, the shape it started at).
            signed, closest = self.body_sdf.query(surf.verts.detach().cpu().numpy())
            as_tensor = partial(torch.as_tensor, dtype=surf.verts.dtype, device=self.device)
            terms["skin"] = L.skin_loss(surf.verts, surf.hm, as_tensor(closest),
                                        as_tensor(abs(signed)), w.skin_reach)
        return terms

    # ---- checkpoints (OptimizedStage) --------------------------------------------------------
    def _after_step(self) -> None:
        self.field.project()

    def _own_state(self) -> dict:
        return {"field": self.field.state(), "generator": self.generator.get_state(),
                "torch_rng": torch.get_rng_state()}

    def _load_own_state(self, state: dict) -> None:
        self._held_surface = None
        self.field.load_state(state["field"])
        self.generator.set_state(state["generator"])
        torch.set_rng_state(state["torch_rng"])

    @torch.no_grad()
    def _face_views(self, surf, faces: torch.Tensor, batch: int = 4) -> np.ndarray:
        """(F,) int64: in how many frames each of `faces` (of the surface `surf`) is the
        nearest surface on some pixel of the person mask, posed with the refined motion."""
        counts = torch.zeros(faces.shape[0], dtype=torch.int64)
        for start in range(0, self.targets.frames, batch):
            frames = torch.arange(start, min(start + batch, self.targets.frames),
                                  device=self.device)
            posed = linear_blend_skinning(surf.verts, surf.skin_w,
                                          self.refiner.bone_transforms(frames), surf.skin_idx)
            frags = rasterize_mesh(self.targets.camera[frames], posed, faces)
            face = frags.rast[..., 3].long()  # face index + 1, 0 where nothing is hit
            on_person = (face > 0) & self.targets.person_mask(frames).to(face.device)
            for hit, keep in zip(face, on_person):
                counts[torch.unique(hit[keep]).cpu() - 1] += 1
        return counts.numpy()

    def finish(self, result_dir: Path, emit) -> None:
        """Extract the templates and write the result folder (outputs.py)."""
        result_dir = Path(result_dir)
        started = time.perf_counter()
        templates = extract_templates(self.field, self.grid, self._fitted_body(),
                                      self.settings.extract, band=2 * self.settings.grid.margin,
                                      views=self._face_views)
        extract_s = time.perf_counter() - started
        write_start = time.perf_counter()
        _, rest_joints = self.body.canonical(self.refiner.shape())
        rig = Rig(tuple(self.body.bone_names), self.body.parents.cpu().numpy(),
                  rest_joints.detach().cpu().numpy())
        write_templates(result_dir, templates, rig)
        transforms = self.refiner.all_bone_transforms().cpu()
        write_motion(result_dir, self.body.name, self.refiner.motion_arrays(self.motion),
                     transforms)
        picks = evenly_spaced(self.targets.frames, self.settings.extract.previews).tolist()
        posed = write_frames(result_dir, templates, transforms, keep=set(picks))
        previews = write_overlays(
            result_dir, templates, posed,
            images={i: (self.targets.image(i).cpu().numpy() * 255).round().astype(np.uint8)
                    for i in picks},
            cameras={i: self.targets.camera[i].to("cpu") for i in picks})
        previews += write_loss_curves(result_dir, "losses", self.losses,
                                      "stage 1 losses (log, each to its own range)")
        for path in previews:
            emit(Event("preview", stage=self.name, path=str(path)))
        timings = stage_timings(dict(self.timings, extract_s=extract_s,
                                     write_s=time.perf_counter() - write_start),
                                self.total_steps)
        write_template_record(result_dir, RunRecord(
            sequence=self.seq.path, body_model=self.body.name, frames=self.targets.frames,
            device=str(self.device), config=self.settings.to_dict(), timings=timings,
            final_losses=self.losses.final()), dict(templates.stats, grid=self.grid_stats))

    def _fitted_body(self) -> FittedBody:
        """The body model at the refined shape; its SDF is the grid's unless the shape moved."""
        with torch.no_grad():
            canon, _ = self.body.canonical(self.refiner.shape())
        verts = canon.detach().cpu().numpy()
        shell = self.body.shell_faces().cpu().numpy()
        sdf = MeshSDF(verts, shell) if self.settings.refine.shape else self.body_sdf
        return FittedBody(verts, shell, self.body.skinning_weights().detach().cpu(), sdf)
