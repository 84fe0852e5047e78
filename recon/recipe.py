"""Recipes: the whole chain of commands that rebuilds a shipped model from nothing.

A recipe is a TOML file of steps, each one ``recon`` command line (a list of words),
run in order by ``recon recipe FILE -o WORK``::

    name = "pifu-small"
    description = "..."

    [[step]]
    name = "scans"                     # a step's name is also its folder: WORK/<name>
    kind = "data"                      # data | train | calibrate | bench
    command = ["synth", "scans", "--count", "80", "--seed", "100", "-o", "{work}/scans"]

Words may name ``{work}`` (the work folder), ``{data}`` (``--data``, default
``{work}``) and ``{step}`` (this step's folder). Every step is a complete command that
can be copied and run by hand (``--dry-run`` prints them). A run can stop and start
again: a finished step (its folder holds ``.recipe_done.json`` with the same command)
is skipped, a ``train`` step whose run folder holds a checkpoint is continued with
``--resume``, and one stopped before its first checkpoint starts over (``--force``).
``--data DIR`` skips the ``data`` steps (the data is there already), and ``--steps N``
caps every training step at N steps, for a smoke run (recorded as such).
Each step runs in its own interpreter, so code that changes on disk during a long
recipe is picked up by the next step.
"""

from __future__ import annotations

import json
import shlex
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional

from .errors import InputError

__all__ = ["Recipe", "RecipeStep", "load_recipe", "shipped_recipe", "RecipeCommand", "STEP_KINDS"]

STEP_KINDS = ("data", "train", "calibrate", "bench")
_DONE = ".recipe_done.json"


@dataclass(frozen=True)
class RecipeStep:
    name: str
    kind: str
    command: tuple[str, ...]

    def words(self, work: Path, data: Path, steps: Optional[int] = None) -> list[str]:
        """The command line with its placeholders filled (and ``--steps`` capped)."""
        values = {"work": str(work), "data": str(data), "step": str(work / self.name)}
        try:
            words = [w.format(**values) for w in self.command]
        except (KeyError, IndexError, ValueError) as e:
            raise InputError(f"recipe step {self.name!r}: a word names an unknown placeholder ({e}); expected "
                             f"{{work}}, {{data}} or {{step}}") from None
        if steps is not None and self.kind == "train":
            if "--steps" not in words:
                raise InputError(f"recipe step {self.name!r}: --steps N needs the step to give --steps")
            i = words.index("--steps")
            words[i + 1] = str(min(int(words[i + 1]), steps))
        return words


@dataclass(frozen=True)
class Recipe:
    name: str
    description: str
    steps: tuple[RecipeStep, ...]
    path: Path


def load_recipe(path: Path) -> Recipe:
    """Read and check a recipe file (every problem named with the step it is in)."""
    import tomllib

    path = Path(path)
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise InputError(f"recipe {path}: no such file") from None
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as e:
        raise InputError(f"recipe {path}: not a readable TOML file ({e})") from None
    raw = data.get("step")
    if not isinstance(data.get("name"), str) or not isinstance(raw, list) or not raw:
        raise InputError(f"recipe {path}: expected a name and at least one [[step]] table")
    steps, seen = [], set()
    for k, s in enumerate(raw):
        where = f"recipe {path}: step {k + 1}"
        if not isinstance(s, dict) or set(s) != {"name", "kind", "command"}:
            raise InputError(f"{where}: expected exactly the keys name, kind and command, got "
                             f"{sorted(s) if isinstance(s, dict) else type(s).__name__}")
        name, kind, command = s["name"], s["kind"], s["command"]
        if not isinstance(name, str) or not name.replace("_", "").replace("-", "").isalnum() or name in seen:
            raise InputError(f"{where}: name {name!r}: expected a new word of letters, digits, '-' or '_'")
        if kind not in STEP_KINDS:
            raise InputError(f"{where} ({name}): kind {kind!r}: expected one of {', '.join(STEP_KINDS)}")
        if not isinstance(command, list) or not command or not all(isinstance(w, str) for w in command):
            raise InputError(f"{where} ({name}): command: expected a list of words")
        seen.add(name)
        steps.append(RecipeStep(name, kind, tuple(command)))
    return Recipe(data["name"], str(data.get("description", "")), tuple(steps), path)


def shipped_recipe(name: str) -> Path:
    """The file of a recipe a method package ships (``<package>/recipes/<name>.toml``),
    found without importing the package."""
    import importlib.util

    from .methods import METHODS

    for entry in METHODS.values():
        spec = importlib.util.find_spec(entry.package)
        for folder in (spec.submodule_search_locations or []) if spec else []:
            path = Path(folder) / "recipes" / f"{name}.toml"
            if path.is_file():
                return path
    raise InputError(f"recipe {name!r}: no such file, and no method ships a recipe of that name")


def _run_step(words: list[str]) -> int:
    """Run one step's ``recon`` command in a fresh interpreter and return its exit status.
    A recipe runs for hours: code changed on disk meanwhile must not meet the modules
    imported before it (an ImportError halfway), and a step's memory is returned when it ends."""
    proc = subprocess.Popen([sys.executable, "-m", "recon.cli", *words])
    try:
        return proc.wait()
    except KeyboardInterrupt:
        # the step had the same Ctrl-C: let it stop on its own (a trainer writes its checkpoint)
        try:
            proc.wait()
        except KeyboardInterrupt:  # a second Ctrl-C: stop it now
            proc.kill()
            proc.wait()
        raise


@dataclass
class RecipeCommand:
    """Run a recipe: every command that rebuilds a shipped model, resumable (recon.recipe)."""

    recipe: str = field(metadata={"help": "a recipe file (.toml), or the name of a shipped one (pifu-small)",
                                  "positional": True})
    output: Path = field(metadata={"help": "work folder: data, runs and models (created; reused to resume)",
                                   "aliases": ("-o",)})
    data: Optional[Path] = field(
        default=None, metadata={"help": "use the data already in this folder and skip the recipe's data steps"}
    )
    steps: Optional[int] = field(
        default=None, metadata={"help": "cap every training step at this many steps (a smoke run)"}
    )
    only: tuple[str, ...] = field(default=(), metadata={"help": "run only these steps (by name)"})
    dry_run: bool = field(default=False, metadata={"help": "print the commands and run nothing"})

    def main(self) -> int:
        path = Path(self.recipe)
        if path.suffix != ".toml" and not path.exists():
            path = shipped_recipe(self.recipe)
        recipe = load_recipe(path)
        names = [s.name for s in recipe.steps]
        unknown = sorted(set(self.only) - set(names))
        if unknown:
            raise InputError(f"only: {unknown} are not steps of {recipe.name} (it has {', '.join(names)})")
        if self.steps is not None and self.steps < 1:
            raise InputError(f"steps: expected a positive step count, got {self.steps}")
        work = Path(self.output)
        data = Path(self.data) if self.data is not None else work
        if self.data is not None and not data.is_dir():
            raise InputError(f"data {data}: no such folder")
        chosen = [s for s in recipe.steps if (not self.only or s.name in self.only)
                  and not (self.data is not None and s.kind == "data")]
        if not self.dry_run:
            work.mkdir(parents=True, exist_ok=True)
        for s in chosen:
            words = s.words(work, data, self.steps)
            line = "recon " + shlex.join(words)
            step_dir = work / s.name
            done = step_dir / _DONE
            if done.is_file() and json.loads(done.read_text(encoding="utf-8")).get("command") == words:
                print(f"[{recipe.name}] {s.name}: done already")
                continue
            if s.kind == "train" and (step_dir / "checkpoint.pt").is_file():
                words = [*words, "--resume"]
                line += " --resume"
            elif s.kind == "train" and (step_dir / "train_config.json").is_file():
                # stopped before its first checkpoint: nothing to continue, so it starts over
                words = [*words, "--force"]
                line += " --force"
            print(f"[{recipe.name}] {s.name}: {line}", flush=True)
            if self.dry_run:
                continue
            step_dir.mkdir(parents=True, exist_ok=True)  # every step writes into its own folder
            t0 = time.perf_counter()
            rc = _run_step(words)
            if rc != 0:
                raise InputError(f"recipe {recipe.name}: step {s.name} failed (exit {rc}); fix it and run the "
                                 f"recipe again to continue from there")
            done.write_text(json.dumps({"command": s.words(work, data, self.steps), "seconds": time.perf_counter() - t0,
                                        "smoke_steps": self.steps}), encoding="utf-8")
        return 0
