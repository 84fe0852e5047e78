"""The ``recon`` command line: one verb per job, each a dataclass with ``main()``.

This is the one module that knows every package, and it only dispatches. Verbs are
named here by ``"module:Class"`` strings with their one-line summaries, and only the
chosen verb's module is imported: ``recon --help`` imports nothing of the work, and
``recon extract`` no network code, no method and no evaluator. Training verbs come
from the method registry (:mod:`recon.methods`).
"""

from __future__ import annotations

import argparse
import importlib
import sys
from typing import Sequence

from .errors import ReconError
from .methods import METHODS

__all__ = ["main", "VERBS", "GROUPS", "resolve"]

#: verb -> ("module:Class", one-line summary; the class docstring's first line, checked by a test)
VERBS: dict[str, tuple[str, str]] = {
    "extract": ("recon.commands:ExtractCommand", "Extract a mesh from a field (built-in shape or mesh file) and write it."),
    "digitize": ("recon.commands:DigitizeCommand",
                 "Digitize a person from one image (or a folder of images) into a watertight mesh."),
    "fit-body": ("recon.commands:FitBodyCommand",
                 "Fit an anny body to a person in one image (its mask and predicted normals) and write it as a mesh."),
    "eval": ("eval.commands:EvalCommand",
             "Evaluate a reconstruction (or a folder of them) against ground truth: Chamfer, P2S, Normal, F-score, IoU."),
    "recipe": ("recon.recipe:RecipeCommand",
               "Run a recipe: every command that rebuilds a shipped model, resumable (recon.recipe)."),
    "report": ("eval.commands:ReportCommand",
               "One self-contained HTML page of a benchmark or run folder: tables, charts and a 3D mesh viewer."),
    "calibrate": ("eval.commands:CalibrateCommand",
                  "Choose a model's inference settings (level, carving, fill) on validation views; writes a calibrated "
                  "model."),
}

#: group -> (summary, {verb: ("module:Class", summary)})
GROUPS: dict[str, tuple[str, dict[str, tuple[str, str]]]] = {
    "synth": ("Generate synthetic ground truth: scans, single-image sets, multi-view videos.", {
        "scans": ("eval.commands:SynthScansCommand",
                  "Generate synthetic clothed-human scans (scan.ply + meta.json per folder), resumable."),
        "single-image": ("eval.commands:SynthSingleImageCommand",
                         "Render a single-image (PIFu-style) set from scan folders: RGB, mask, normals, depth, cameras."),
        "video": ("eval.commands:SynthVideoCommand",
                  "Generate a synthetic multi-view video of a clothed subject in the ZJU-MoCap layout, resumable."),
    }),
    "train": ("Train a method's model.", {
        **{name: (entry.train_command, entry.train_summary) for name, entry in METHODS.items()},
        "normals": ("pifu.normals_training:NormalTrainConfig",
                    "Train a front/back normal net (PIFuHD's) on a single-image set."),
        "segmenter": ("pifu.segmenter_training:SegmenterTrainConfig",
                      "Train the person segmenter on a photo-like single-image set."),
        "body-regressor": ("pifu.body_regressor_training:BodyRegressorTrainConfig",
                           "Train the body regressor (pose and phenotype from the person's crop) on a single-image set "
                           "of anny scans."),
    }),
    "video": ("Reconstruct a person from a multi-view video (Neural Body).", {
        "train": (METHODS["neuralbody"].train_command, METHODS["neuralbody"].train_summary),
        "calibrate": ("neuralbody.commands:VideoCalibrateCommand",
                      "Choose a Neural Body model's surface level (density or distance) by its meshes' silhouette IoU "
                      "in the training views."),
        "mesh": ("neuralbody.commands:VideoMeshCommand",
                 "Mesh frames of a video with a trained (calibrated) Neural Body model: one watertight mesh per frame."),
        "render": ("eval.commands:VideoRenderCommand",
                   "Render frames of a video into a camera with a trained video model; PSNR and SSIM against its images."),
    }),
    "bench": ("Benchmarks that print figures and write JSON (+ a chart).", {
        "atlas": ("eval.commands:BenchAtlasCommand",
                  "Every method and setting on the same held-out views: accuracy against seconds and memory, Pareto "
                  "fronts."),
        "stress": ("eval.commands:BenchStressCommand",
                   "How each method degrades (masks, occlusion, framing, camera, pose, clothes, video noise): where each breaks."),
        "extract": ("eval.commands:BenchExtractCommand",
                    "Benchmark adaptive vs dense extraction on a posed anny body (JSON + PNG chart)."),
        "extract-repeat": ("eval.commands:BenchExtractRepeatCommand",
                           "Repeat one adaptive extraction against the dense one and count the runs that differ "
                           "(a diagnostic, JSON)."),
        "render": ("eval.commands:BenchRenderCommand",
                   "Benchmark the CPU renderer: milliseconds per view of an anny body (JSON)."),
        "eval": ("eval.commands:BenchEvalCommand",
                 "Benchmark the evaluator against a PIFuHD/ICON-style trimesh evaluator (JSON + PNG chart)."),
        "synth": ("eval.commands:BenchSynthCommand",
                  "Benchmark synthetic data generation: scans and 512² single-image views (JSON)."),
        "digitize": ("eval.commands:BenchDigitizeCommand",
                     "Benchmark single-image digitization on held-out synthetic views: Chamfer/P2S/Normal and seconds "
                     "(JSON + chart)."),
        "fit-body": ("eval.commands:BenchFitBodyCommand",
                     "Benchmark body fitting on held-out views: joint and vertex errors, limb depth order, seconds "
                     "(JSON)."),
        "normals": ("eval.commands:BenchNormalsCommand",
                    "Benchmark a front/back normal net on held-out views: mean angular error of each map (JSON)."),
        "segment": ("eval.commands:BenchSegmentCommand",
                    "Benchmark the automatic segmenters on held-out views: mask IoU against the exact masks (JSON)."),
        "video": ("eval.commands:BenchVideoCommand",
                  "Benchmark a video model's meshes and held-out renderings against GT, with the body and visual-hull "
                  "baselines (JSON)."),
        "video-curve": ("eval.commands:BenchVideoCurveCommand",
                        "Benchmark a video model's accuracy against its training time, snapshot by snapshot (JSON + PNG "
                        "chart)."),
        "video-step": ("neuralbody.bench_step:BenchVideoStepCommand",
                       "Benchmark the cost of a Neural Body training step by config and sample region, side by side "
                       "(JSON)."),
        "compare": ("eval.commands:BenchCompareCommand",
                    "Compare two benchmark records view by view: paired differences of each metric (JSON)."),
        "table": ("eval.commands:BenchTableCommand",
                  "Several benchmark records as one table (Markdown + JSON) and a Chamfer-vs-seconds chart."),
    }),
}


def resolve(target: str) -> type:
    """The command class a ``"module:Class"`` string names (imported now)."""
    module, _, name = target.partition(":")
    return getattr(importlib.import_module(module), name)


def _chosen(argv: Sequence[str]) -> tuple[str | None, str | None]:
    """The verb (and sub-verb of a group) that ``argv`` asks for, before any parsing:
    the first one or two words that are not options."""
    words = [a for a in argv if not a.startswith("-")]
    verb = words[0] if words else None
    sub = words[1] if verb in GROUPS and len(words) > 1 else None
    return verb, sub


def build_parser(argv: Sequence[str] = ()) -> argparse.ArgumentParser:
    """The parser, with the flags of the verb ``argv`` names only (the others are
    listed by name and summary, their modules not imported)."""
    from .cliargs import add_dataclass_arguments

    verb, sub_verb = _chosen(argv)
    parser = argparse.ArgumentParser(prog="recon",
                                     description="Reconstruct clothed people as 3D meshes through implicit fields.")
    sub = parser.add_subparsers(dest="verb", metavar="VERB", required=True)

    def add(subparsers, name: str, target: str, summary: str, chosen: bool) -> None:
        p = subparsers.add_parser(name, help=summary, description=summary)
        if chosen:
            cls = resolve(target)
            add_dataclass_arguments(p, cls)
            p.set_defaults(command_cls=cls)

    for name, (target, summary) in VERBS.items():
        add(sub, name, target, summary, name == verb)
    for group, (summary, verbs) in GROUPS.items():
        gp = sub.add_parser(group, help=summary, description=summary)
        gsub = gp.add_subparsers(dest=f"{group}_verb", metavar=group.upper(), required=True)
        for name, (target, text) in verbs.items():
            add(gsub, name, target, text, group == verb and name == sub_verb)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    from .cliargs import dataclass_from_args

    argv = list(sys.argv[1:] if argv is None else argv)
    try:
        parser = build_parser(argv)
        ns = parser.parse_args(argv)
        command = dataclass_from_args(ns.command_cls, ns)
        return int(command.main() or 0)
    except ReconError as exc:
        print(f"recon: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as exc:
        # a resumable job says what it kept; other verbs write every output atomically
        print(f"recon: interrupted; {str(exc) or 'no partial output was left behind'}", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
