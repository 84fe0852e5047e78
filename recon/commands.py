"""The ``recon extract`` and ``recon digitize`` verbs: each a dataclass with ``main()``.

Both end in the one pipeline, :func:`recon.pipeline.field_to_mesh`. ``digitize``
finds its method through :mod:`recon.methods`, so this module imports no network code.
"""

from __future__ import annotations

import dataclasses
import functools
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal, Optional

from .errors import InputError, ReconError
from .extract import ExtractConfig
from .image import IMAGE_SUFFIXES, MAX_IMAGE_PIXELS
from .parallel import ExecutorConfig
from .post import PostConfig, digitize_post

__all__ = ["ExtractCommand", "DigitizeCommand", "SurfaceOverrides", "IMAGE_SUFFIXES"]



def _print_written(path: Path, record: dict) -> None:
    s = record["extraction"]
    dropped = next((step["details"] for step in record.get("post", {}).get("steps", [])
                    if step["name"] == "remove_small_components"), {})
    speck = (f"; dropped {dropped['components_removed']} small components ({dropped['faces_removed']} faces)"
             if dropped.get("components_removed") else "")
    print(f"wrote {path}: {record['vertices']} vertices, {record['faces']} faces, watertight={record['watertight']}"
          f"{speck}; {s['mode']} {s['resolution']}: {s['evaluations']} evaluations ({100 * s['evaluated_fraction']:.2f}% "
          f"of dense); {record['seconds']['total']:.2f} s")
    target = record.get("target_error")
    if target:
        tried = ", ".join(str(st["resolution"]) for st in target["steps"])
        print(f"target error {target['target_error_cm']:g} cm: {'met' if target['met'] else 'NOT met'} at "
              f"{target['chosen_resolution']} (tried {tried}; {target['seconds']:.2f} s)")


@dataclass
class ExtractCommand:
    """Extract a mesh from a field (built-in shape or mesh file) and write it."""

    field_spec: str = field(
        metadata={
            "help": "the field: sphere, box, torus, capsules (a 1.8 m stick figure) or mesh:PATH",
            "flag": "--field",
            "metavar": "FIELD",
        }
    )
    output: Path = field(metadata={"help": "output mesh (.obj, .ply or .glb)", "aliases": ("-o",)})
    extract: ExtractConfig = field(default_factory=ExtractConfig, metadata={"group": "extraction"})
    post: PostConfig = field(default_factory=PostConfig, metadata={"group": "post-processing"})
    bounds: Optional[tuple[float, float, float, float, float, float]] = field(
        default=None,
        metadata={"help": "override the field's box: XMIN YMIN ZMIN XMAX YMAX ZMAX in metres", "metavar": "M"},
    )
    stats: Optional[Path] = field(default=None, metadata={"help": "write a JSON record of the run here"})
    force: bool = field(default=False, metadata={"help": "overwrite existing output files"})

    def main(self) -> int:
        from .field import Bounds, field_from_spec
        from .io import check_output_path, write_json, write_mesh
        from .pipeline import field_to_mesh

        # Check every output before any heavy work, so a typo costs nothing.
        check_output_path(self.output, force=self.force)
        if self.stats is not None:
            check_output_path(self.stats, force=self.force, suffixes=(".json",))
        bounds = None
        if self.bounds is not None:
            bounds = Bounds(tuple(self.bounds[:3]), tuple(self.bounds[3:]))
        fld = field_from_spec(self.field_spec, bounds)
        for note in getattr(fld, "notes", ()):
            print(f"note: {note}", file=sys.stderr)
        result = field_to_mesh(fld, self.extract, self.post)
        write_mesh(result.mesh, self.output, force=self.force)
        _print_written(self.output, result.record)
        if self.stats is not None:
            write_json({**result.record, "output": str(self.output)}, self.stats, force=self.force)
        return 0


@dataclass
class SurfaceOverrides:
    """How the occupancy becomes a surface, where it should differ from the model file's settings."""

    level: Optional[float] = field(
        default=None, metadata={"help": "occupancy level of the surface (default: the model file's)"},
    )
    depth_margin_m: Optional[float] = field(
        default=None,
        metadata={"help": "carve away occupancy more than this (m) in front of or behind the model's predicted depth "
                          "maps (default: the model file's; inf: no carving)"},
    )
    silhouette_fill: Optional[float] = field(
        default=None,
        metadata={"help": "fill rays through the mask that never reach the level: their surface goes where the "
                          "occupancy is at least this fraction of the ray's maximum (default: the model file's; "
                          "0: no fill)"},
    )
    silhouette_fill_floor: Optional[float] = field(
        default=None,
        metadata={"help": "do not fill a masked ray whose occupancy never exceeds this: the mask is taken to be wrong "
                          "there (default: the model file's)"},
    )

    def as_kwargs(self) -> dict:
        return {"level": self.level, "depth_margin_m": self.depth_margin_m, "silhouette_fill": self.silhouette_fill,
                "silhouette_fill_floor": self.silhouette_fill_floor}




@dataclass
class DigitizeCommand:
    """Digitize a person from one image (or a folder of images) into a watertight mesh."""

    image: Path = field(metadata={"help": "RGB/RGBA image, or a folder of images", "positional": True})
    output: Path = field(metadata={"help": "output mesh (.ply/.obj/.glb), or a folder for a folder of images", "aliases": ("-o",)})
    method: str = field(default="pifu", metadata={"help": "the single-image method (recon.methods)"})
    mask: Optional[Path] = field(
        default=None,
        metadata={"help": "subject mask (white = person), or a folder of masks named like the images; default: "
                          "NAME_mask.png (or .jpg, ...) beside NAME.png, as PIFu's samples come (such files are "
                          "never digitized themselves), else the alpha channel if it is a matte, else automatic "
                          "segmentation (--segmenter)"},
    )
    segmenter: Literal["auto", "learned", "grabcut"] = field(
        default="auto",
        metadata={"help": "how an image without a mask or matte is segmented: learned (a small network trained on "
                          "photo-like renders, shipped), grabcut (classical, reliable on a plain backdrop), or auto: "
                          "both, GrabCut's mask where the learned one agrees with it, else the learned one"})
    segmenter_weights: Optional[Path] = field(
        default=None, metadata={"help": "the learned segmenter's model.safetensors (default: the shipped one)"})
    save_mask: Optional[Path] = field(
        default=None,
        metadata={"help": "write the mask actually used here (a .png; for a folder of images, a folder of "
                          "<image stem>.png, rewritten with its mesh), at the image's size, to check it"})
    save_body: Optional[Path] = field(
        default=None,
        metadata={"help": "with --method body-guided: write the body fitted to the image (a mesh in the output's "
                          "frame; for a folder of images, a folder of <image stem>.ply)"})
    body: Optional[Path] = field(
        default=None,
        metadata={"help": "with --method body-guided: use this body instead of fitting one (a mesh in the output's "
                          "frame, as recon fit-body and --save-body write it; for a folder of images, a folder of "
                          "<image stem>.ply)"})
    camera: Optional[Path] = field(
        default=None,
        metadata={"help": "camera JSON (as recon synth writes): the mesh comes out in its world frame; or a folder "
                          "of <image stem>.json; default: the image's own orthographic frame"},
    )
    checkpoint: Optional[Path] = field(
        default=None, metadata={"help": "model.safetensors from recon train (default: the method's shipped model)"}
    )
    resolution: int = field(default=256, metadata={"help": "extraction grid resolution along the view cube"})
    target_error_cm: Optional[float] = field(
        default=None, metadata={"flag": "--target-error", "metavar": "CM",
                                "help": "instead of --resolution: the cheapest resolution whose mesh is within CM of "
                                        "the field's own surface, found coarse to fine (recon.target; the record's "
                                        "target_error lists the resolutions tried)"})
    max_resolution: int = field(default=512, metadata={"help": "with --target-error: the finest resolution tried"})
    dense: bool = field(default=False, metadata={"help": "evaluate the dense grid instead of adaptively"})
    coarse_resolution: int = field(
        default=ExtractConfig.coarse_resolution,
        metadata={"help": "adaptive: blocks along the view cube; isolated parts smaller than a block can be missed"})
    memory_limit_gb: Optional[float] = field(
        default=None, metadata={"help": "refuse extraction work estimated above this many GB (default: 80%% of "
                                        "available memory)"})
    interpolation: Literal["auto", "linear", "logit"] = field(
        default="auto", metadata={"help": "vertex placement on grid edges: logit (auto, for occupancy: no terraces) "
                                          "or linear (the values themselves)"})
    surface: SurfaceOverrides = field(default_factory=SurfaceOverrides, metadata={"group": "surface"})
    colors: bool = field(default=True, metadata={"help": "vertex colours sampled from the image (front projection)"})
    subject_size_m: float = field(
        default=1.7, metadata={"help": "without a camera: the larger side of the subject's mask box in metres"}
    )
    subject_depth_m: Optional[float] = field(
        default=None, metadata={"help": "with a camera: camera depth of the subject's centre (default: width/scale)"}
    )
    output_frame: Literal["upright", "image"] = field(
        default="upright",
        metadata={"flag": "--frame",
                  "help": "without a camera, the mesh's frame: upright (y up, feet at y = 0, facing +Z, metres) or "
                          "image (x right, y down, z away from the viewer, as the image's pixels)"})
    device: Literal["auto", "cpu", "cuda"] = field(
        default="auto", metadata={"help": "where the network runs (auto: CUDA when torch sees a GPU)"})
    post: PostConfig = field(default_factory=digitize_post, metadata={"group": "post-processing"})
    keep_all: bool = field(
        default=False, metadata={"help": "keep every connected component of the surface (by default those below 0.1%% "
                                         "of its area, specks, are dropped: docs/PIFU.md)"})
    max_image_pixels: int = field(
        default=MAX_IMAGE_PIXELS, metadata={"help": "refuse image files whose header claims more pixels (before decoding)"})
    workers: int = field(default=1, metadata={"help": "a folder of images: processes (or Ray tasks) digitizing at "
                                                      "once, each loading the model"})
    executor: ExecutorConfig = field(default_factory=ExecutorConfig, metadata={"group": "execution"})
    stats: Optional[Path] = field(default=None, metadata={"help": "write a JSON record of the run here"})
    force: bool = field(default=False, metadata={"help": "overwrite existing outputs"})

    def jobs(self) -> list[tuple[Path, Optional[Path], Optional[Path], Path]]:
        """(image, mask, camera file, output) per image. Every input is checked first (its
        header against ``--max-image-pixels``, its mask and camera file), then the outputs:
        a rejected run writes nothing, not even an empty folder."""
        from .camera import load_camera
        from .image import MASK_SUFFIX, check_image_pixels, is_mask_name, sibling_mask
        from .io import MESH_SUFFIXES, check_output_path

        if not self.image.exists():
            raise InputError(f"image {self.image}: no such file or folder")
        if not self.image.is_dir():
            if self.save_mask is not None:
                check_output_path(self.save_mask, force=self.force, suffixes=(".png",))
            if self.save_body is not None:
                check_output_path(self.save_body, force=self.force, suffixes=MESH_SUFFIXES)
            if self.body is not None and not self.body.is_file():
                raise InputError(f"--body {self.body}: no such file (expected a body mesh as recon fit-body writes)")
            return [(self.image, self.mask, self.camera, check_output_path(self.output, force=self.force))]
        files = sorted(p for p in self.image.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES and p.is_file())
        images = [p for p in files if not is_mask_name(p)]  # PIFu's NAME_mask.png are masks, never people
        image_stems = {p.stem for p in images}
        for p in files:
            if is_mask_name(p) and p.stem.removesuffix(MASK_SUFFIX) not in image_stems:
                print(f"note: skipped {p.name}: named like a mask (NAME{MASK_SUFFIX}) with no NAME image beside it",
                      file=sys.stderr)
        if not images:
            raise InputError(f"image folder {self.image}: no images inside (expected {', '.join(IMAGE_SUFFIXES)})")
        if self.save_mask is not None and self.save_mask.suffix:
            raise InputError(f"--save-mask {self.save_mask}: IMAGE {self.image} is a folder, so --save-mask must "
                             "be a folder too (one <image stem>.png per image)")
        if self.save_body is not None and self.save_body.suffix:
            raise InputError(f"--save-body {self.save_body}: IMAGE {self.image} is a folder, so --save-body must "
                             "be a folder too (one <image stem>.ply per image)")
        if self.output.suffix.lower() in MESH_SUFFIXES:
            raise InputError(f"-o {self.output}: IMAGE {self.image} is a folder, so the output must be a folder "
                             f"(one <image stem>.ply per image), not a {self.output.suffix} file")
        if self.output.exists() and not self.output.is_dir():
            raise InputError(f"output folder {self.output} exists and is not a folder")
        if not self.output.parent.is_dir():
            raise InputError(f"output folder {self.output}: its parent {self.output.parent} does not exist")
        stems: dict[str, Path] = {}
        for img in images:
            if img.stem in stems:
                raise InputError(f"image folder {self.image}: {stems[img.stem].name} and {img.name} would both be "
                                 f"written to {img.stem}.ply (expected one image per name)")
            stems[img.stem] = img
        for name, path in (("mask", self.mask), ("camera", self.camera), ("body", self.body)):
            if path is not None and not path.is_dir():
                raise InputError(f"--{name} {path}: expected a folder when IMAGE is a folder")
        jobs = []
        for img in images:
            check_image_pixels(img, "image", self.max_image_pixels)
            mask = sibling_mask(img) if self.mask is None else None
            if self.mask is not None:
                found = sorted(p for p in self.mask.iterdir() if p.stem == img.stem)
                if not found:
                    raise InputError(f"mask folder {self.mask}: no mask for {img.name} (expected {img.stem}.<ext>)")
                mask = found[0]
            if mask is not None:
                check_image_pixels(mask, "mask", self.max_image_pixels)
            cam = None
            if self.camera is not None:
                cam = self.camera / f"{img.stem}.json"
                if not cam.is_file():
                    raise InputError(f"camera folder {self.camera}: no {cam.name} for {img.name}")
                load_camera(cam)
            if self.body is not None and not (self.body / f"{img.stem}.ply").is_file():
                raise InputError(f"body folder {self.body}: no {img.stem}.ply for {img.name}")
            jobs.append((img, mask, cam, self.output / f"{img.stem}.ply"))
        return jobs

    def _given_body(self, image: Path, folder: bool) -> Optional[Path]:
        if self.body is None:
            return None
        return self.body / f"{image.stem}.ply" if folder else self.body

    def _body_path(self, image: Path, folder: bool) -> Optional[Path]:
        if self.save_body is None:
            return None
        return self.save_body / f"{image.stem}.ply" if folder else self.save_body

    def _mask_path(self, image: Path, folder: bool) -> Optional[Path]:
        if self.save_mask is None:
            return None
        return self.save_mask / f"{image.stem}.png" if folder else self.save_mask

    def main(self) -> int:
        from .io import check_output_path, prepare_output_folder, write_json
        from .methods import load_method
        from .parallel import run_jobs

        from .train import resolve_device

        load_method(self.method, "image")  # an unknown method or device is refused before anything else
        resolve_device(self.device)
        if self.save_body is not None and self.method != "body-guided":
            raise InputError(f"--save-body {self.save_body}: only --method body-guided fits a body "
                             f"(got --method {self.method})")
        if self.body is not None and self.method != "body-guided":
            raise InputError(f"--body {self.body}: only --method body-guided reads a body (got --method {self.method})")
        if self.keep_all:
            self.post = dataclasses.replace(self.post, keep_largest=False, min_component_faces=None,
                                            min_component_area_fraction=None)
        if not isinstance(self.workers, int) or self.workers < 1:
            raise InputError(f"workers: expected at least 1, got {self.workers}")
        jobs = self.jobs()
        if self.stats is not None:
            check_output_path(self.stats, force=self.force, suffixes=(".json",))
        self._extract().validate()
        folder = self.image.is_dir()
        if folder:
            prepare_output_folder(self.output)
            if self.save_mask is not None:
                prepare_output_folder(self.save_mask)
            if self.save_body is not None:
                prepare_output_folder(self.save_body)
        todo = [job for job in jobs if not (folder and job[3].exists() and not self.force)]  # a re-run resumes
        if len(todo) < len(jobs):
            print(f"kept {len(jobs) - len(todo)} mesh(es) already in {self.output} (--force redoes them)",
                  file=sys.stderr)
        records, failed = [], []

        def report(result: dict) -> None:
            if "error" in result:
                failed.append(Path(result["image"]))
                print(f"error: {Path(result['image']).name}: {result['error']}", file=sys.stderr)
                return
            record = result["record"]
            records.append(record)
            for note in record["notes"]:
                print(f"note: {note}", file=sys.stderr)
            _print_written(Path(record["output"]), record)

        run_jobs(digitize_item, [(self, *job, folder) for job in todo], workers=self.workers,
                 executor=self.executor, on_result=report)
        if self.stats is not None and records:
            write_json(records[0] if len(records) == 1 and not folder else {"images": records}, self.stats,
                       force=self.force)
        if failed:
            print(f"error: {len(failed)} of {len(todo)} image(s) failed: {', '.join(p.name for p in failed)}; "
                  "a re-run without --force redoes only these", file=sys.stderr)
            return 1
        return 0

    def _extract(self) -> ExtractConfig:
        return ExtractConfig(resolution=self.resolution, dense=self.dense, coarse_resolution=self.coarse_resolution,
                             memory_limit_gb=self.memory_limit_gb, interpolation=self.interpolation,
                             target_error_cm=self.target_error_cm, max_resolution=self.max_resolution)


@functools.lru_cache(maxsize=2)
def _loaded_model(method: str, checkpoint: Optional[Path], device: str):
    """A method's model, loaded once per process (a worker digitizes many images)."""
    from .methods import load_method
    from .train import resolve_device

    return load_method(method, "image").load(checkpoint, resolve_device(device))


def digitize_item(cmd: DigitizeCommand, image: Path, mask: Optional[Path], camera: Optional[Path], out: Path,
                  folder: bool) -> dict:
    """One image of ``recon digitize`` (a job of :func:`recon.parallel.run_jobs`):
    ``{"record": ...}`` once its mesh is written, or, in folder mode, ``{"error": ...}``
    when this image fails (a bad input, a field without surface), so the others go on."""
    from .camera import load_camera
    from .io import check_output_path, write_mesh
    from .pipeline import field_to_mesh

    model = _loaded_model(cmd.method, cmd.checkpoint, cmd.device)
    try:
        out = check_output_path(out, force=cmd.force)
        source = model.field(
            image, mask, load_camera(camera) if camera is not None else None, subject_depth_m=cmd.subject_depth_m,
            subject_size_m=cmd.subject_size_m, max_image_pixels=cmd.max_image_pixels,
            output_frame=cmd.output_frame, save_mask=cmd._mask_path(image, folder), segmenter=cmd.segmenter,
            segmenter_weights=cmd.segmenter_weights, **cmd.surface.as_kwargs(),
            **({"save_body": cmd._body_path(image, folder), "force": cmd.force} if cmd.save_body is not None else {}),
            **({"body": cmd._given_body(image, folder)} if cmd.body is not None else {}),
        )
        result = field_to_mesh(source, cmd._extract(), cmd.post, colors=cmd.colors)
        write_mesh(result.mesh, out, force=cmd.force)
    except ReconError as exc:
        if not folder:
            raise
        return {"image": str(image), "error": str(exc)}
    return {"image": str(image), "record": {"method": cmd.method, **result.record, "output": str(out)}}


@dataclass
class FitBodyCommand:
    """Fit an anny body to a person in one image (its mask and predicted normals) and write it as a mesh."""

    image: Path = field(metadata={"help": "RGB/RGBA image of one person", "positional": True})
    output: Path = field(metadata={"help": "output body mesh (.ply/.obj/.glb), in the frame recon digitize writes "
                                           "meshes in", "aliases": ("-o",)})
    params: Optional[Path] = field(
        default=None, metadata={"help": "also write the fitted parameters (phenotype, pose, placement, scores) as "
                                        "JSON (recon.bodyfit, format recon-body-fit/1)"})
    mask: Optional[Path] = field(
        default=None, metadata={"help": "subject mask (white = person); default: the alpha channel if it is a matte, "
                                        "else automatic segmentation (--segmenter)"})
    segmenter: Literal["auto", "learned", "grabcut"] = field(
        default="auto", metadata={"help": "how an image without a mask or matte is segmented (as recon digitize)"})
    camera: Optional[Path] = field(
        default=None, metadata={"help": "camera JSON: the body comes out in its world frame (default: the image's "
                                        "own orthographic frame, as recon digitize)"})
    checkpoint: Optional[Path] = field(
        default=None, metadata={"help": "a body-guided model.safetensors (its crop and normal net; default: the "
                                        "shipped one)"})
    subject_size_m: float = field(
        default=1.7, metadata={"help": "without a camera: the larger side of the subject's mask box in metres"})
    subject_depth_m: Optional[float] = field(
        default=None, metadata={"help": "with a camera: camera depth of the subject's centre (default: width/scale)"})
    output_frame: Literal["upright", "image"] = field(
        default="upright", metadata={"flag": "--frame", "help": "without a camera: upright (y up, feet at y = 0, "
                                                                 "facing +Z) or image (x right, y down, z away)"})
    device: Literal["auto", "cpu", "cuda"] = field(default="auto", metadata={"help": "where the normal net runs"})
    max_image_pixels: int = field(
        default=MAX_IMAGE_PIXELS, metadata={"help": "refuse image files whose header claims more pixels (before decoding)"})
    force: bool = field(default=False, metadata={"help": "overwrite existing outputs"})

    def main(self) -> int:
        import numpy as np
        import trimesh

        from .camera import load_camera
        from .image import load_subject
        from .io import MESH_SUFFIXES, check_output_path, write_json, write_mesh
        from .methods import load_method
        from .train import resolve_device

        if not self.image.is_file():
            raise InputError(f"image {self.image}: no such file")
        out = check_output_path(self.output, force=self.force, suffixes=MESH_SUFFIXES)
        params = None if self.params is None else check_output_path(self.params, force=self.force, suffixes=(".json",))
        camera = load_camera(self.camera) if self.camera is not None else None
        from pifu.digitize import output_transform, segmenter_of

        rec = load_method("body-guided", "image").load(self.checkpoint, resolve_device(self.device))
        loaded = load_subject(self.image, self.mask, max_pixels=self.max_image_pixels,
                              segment=segmenter_of(self.segmenter))
        prepared = rec.prepare(loaded, camera, subject_depth_m=self.subject_depth_m,
                               subject_size_m=self.subject_size_m)
        fit = rec.fit_body(prepared)
        to_out, frame_name = output_transform(prepared, self.output_frame)
        cam_pts = prepared.frame.world_to_camera(np.asarray(fit.posed.vertices, np.float64))
        faces = np.asarray(fit.posed.faces)
        if np.linalg.det(to_out[:3, :3]) < 0:
            faces = faces[:, ::-1]
        write_mesh(trimesh.Trimesh(cam_pts @ to_out[:3, :3].T + to_out[:3, 3], faces, process=False), out,
                   force=self.force)
        why = rec.plausibility(fit)
        for note in loaded.notes:
            print(f"note: {note}", file=sys.stderr)
        if why is not None:
            print(f"warning: {why}: the body may not match the person (recon digitize --method body-guided would "
                  f"fall back to the unguided model)", file=sys.stderr)
        if params is not None:
            # the parameters pose the body in the image camera's world; to_output takes that to the mesh's frame
            world_to_out = to_out @ np.vstack([np.hstack([prepared.frame.R, prepared.frame.t[:, None]]), [0, 0, 0, 1]])
            record = {**fit.to_dict(), "image": str(self.image), "mesh": str(out), "mesh_frame": frame_name,
                      "world_to_mesh_frame": world_to_out.tolist(), "mask_source": loaded.mask_source,
                      "plausible": why is None, **({"implausible_because": why} if why else {})}
            write_json(record, params, force=self.force)
        print(f"wrote {out} ({frame_name}): silhouette IoU {fit.silhouette_iou:.3f}, {fit.seconds:.1f} s"
              + (f"; parameters in {params}" if params is not None else ""))
        return 0
