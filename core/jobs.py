"""The job catalogue: every step ChuteScope runs on a take, behind one door.

Each stage module exports `Config` (a dataclass with `from_dict`) and
`run(take: Take, config, progress) -> summary`; this module names them, decides which steps a
take calls for (its kind: uplook cameras, ground gimbal cameras, the payload's upward camera),
and runs one step or the whole pipeline. The CLI and Blender's operators are two thin front
doors onto these same jobs.

    run_job("track-vent", take, {"vent_diameter_m": 1.5, "range_m": 45}, progress)
    run_pipeline(take, until="canopy-products")

Progress has one shape everywhere: progress(done, total, *, stage=None, frame=None, failed=False)
— `stage` a few words for what is being counted, `frame` the frame set just finished, `failed`
whether it failed. A pipeline's step passes its own name as the stage."""
from __future__ import annotations

import importlib
from dataclasses import dataclass
from typing import Callable

from .errors import InputError
from .footage.take import Take, load_take
from .options import JobOptions


@dataclass(frozen=True)
class JobSpec:
    name: str
    module: str        # under chutescope.core
    what: str          # one line for listings and errors
    run: str = "run"   # the module's entry
    config: str = "Config"

    def entry(self) -> tuple[type, Callable]:
        """(Config class, run function), imported now: heavy stages load only when they run."""
        module = importlib.import_module(f"{__package__}.{self.module}")
        return getattr(module, self.config), getattr(module, self.run)


JOBS: dict[str, JobSpec] = {spec.name: spec for spec in (
    JobSpec("calibrate", "calibration.calibration_job", "rig calibration from the take's target-board footage"),
    JobSpec("reconstruct", "reconstruction.reconstruct_job", "in-flight pose correction, then point clouds of every frame set"),
    JobSpec("track-vent", "tracking.track_job", "the vent in every camera, triangulated"),
    JobSpec("track-system", "tracking.system_track_job", "canopy and payload in the ground cameras, triangulated (TSPI)"),
    JobSpec("track-canopy-relative", "tracking.canopy_relative_job", "the canopy from the payload's upward camera"),
    JobSpec("canopy-products", "products.products_job", "area, tilt, velocities, skirt, profile from the clouds"),
    JobSpec("system-products", "products.system_products_job", "swing frequency, plumb angle, angle of attack"),
    JobSpec("canopy-relative-products", "tracking.canopy_relative_job", "plots of the canopy-relative track",
            run="run_plots", config="PlotsConfig"),
    JobSpec("products", "jobs", "every product the take's tracks and clouds allow",
            run="run_products", config="ProductsJobConfig"),
    JobSpec("fea", "fea.fea_job", "the FEA mesh aligned with and compared to the clouds"),
    JobSpec("fea-overlay", "fea.fea_overlay", "the FEA comparison and what Blender's overlay shows of it",
            run="run_overlay", config="OverlayConfig"),
    JobSpec("report", "report.take_report", "TAKE/analysis/report.html"),
    JobSpec("export", "reconstruction.ply_export", "the clouds as PLY files"),
)}

UPLOOK, GROUND, PAYLOAD_CAMERA = "uplook", "ground", "payload camera"


def take_kind(take: Take) -> str:
    """Ground gimbal cameras (a gimbal file on any camera), the payload's upward camera alone, or
    static uplook cameras watching the canopy from below (the default)."""
    if any(c.gimbal for c in take.cameras):
        return GROUND
    if take.payload_camera is not None and _static_cameras(take) == []:
        return PAYLOAD_CAMERA
    return UPLOOK


def _static_cameras(take: Take) -> list[str]:
    """The cameras on the ground that see the canopy (all but the payload's)."""
    payload = take.payload_camera.camera if take.payload_camera else None
    return [n for n in take.camera_names if n != payload]


def pipeline_steps(take: Take) -> list[str]:
    """The jobs `run` runs on this take, in order."""
    kind = take_kind(take)
    if kind == GROUND:
        steps = ["track-system", "system-products"]
    elif kind == UPLOOK:
        steps = ["reconstruct", "track-vent", "canopy-products"] + (["fea"] if take.fea else [])
    else:
        steps = []
    if take.payload_camera is not None:
        steps += ["track-canopy-relative", "canopy-relative-products"]
    return steps + ["report"]


def job_config(name: str, config=None):
    """The job's Config from None, a dict (checked: unknown keys are an error) or a Config."""
    cls, _ = _spec(name).entry()
    if config is None or isinstance(config, dict):
        return cls.from_dict(config or {})
    if isinstance(config, cls):
        return config
    raise InputError(f"the {name} job's options must be a dict, not {type(config).__name__}")


def run_job(name: str, take: Take, config=None, progress=None):
    """Run one job of the catalogue on the take; returns its summary."""
    if not isinstance(take, Take):
        raise TypeError(f"run_job takes a Take (core.footage.take.load_take), not {type(take).__name__}")
    config = job_config(name, config)
    _, run = _spec(name).entry()
    return run(take, config, progress)


def run_job_at(name: str, take_file: str, config=None, progress=None):
    """run_job on the take at a path: what a job process runs (it loads the take itself)."""
    return run_job(name, load_take(take_file), config, progress)


def _spec(name: str) -> JobSpec:
    try:
        return JOBS[name]
    except KeyError:
        raise InputError(f"no job {name!r}", fix="choose one of: " + ", ".join(JOBS)) from None


# ---- the pipeline -------------------------------------------------------------------------------
def run_pipeline(take: Take, *, until: str | None = None, start: str | None = None,
                 configs: dict | None = None, progress=None, on_step=None) -> dict:
    """Every job the take's kind calls for, in order, from `start` to `until` (both included).
    Each job resumes where a run before it stopped (the reconstruction keeps finished frame sets).
    configs: {job: options}; on_step(name, summary) after each step. Returns {job: summary}."""
    steps = pipeline_steps(take)
    for option, value in (("--from", start), ("--until", until)):
        if value is not None and value not in steps:
            raise InputError(f"{option} {value!r} is not a step for this {take_kind(take)} take", path=take.file,
                             fix="choose one of: " + ", ".join(steps))
    first = steps.index(start) if start else 0
    last = steps.index(until) if until else len(steps) - 1
    if first > last:
        raise InputError(f"--from {start} comes after --until {until}", fix="the steps run " + " -> ".join(steps))
    configs = dict(configs or {})
    if "canopy-products" in steps[first:last + 1] and "report" in steps[first:last + 1]:
        # the report is its own last step, after the FEA comparison
        configs["canopy-products"] = dict(configs.get("canopy-products") or {}, report=False)
    summaries = {}
    for name in steps[first:last + 1]:
        step_progress = None if progress is None else _staged(progress, name)
        summaries[name] = run_job(name, take, configs.get(name), step_progress)
        if on_step is not None:
            on_step(name, summaries[name])
    return summaries


def _staged(progress, name: str):
    def step_progress(done, total, *, stage=None, frame=None, failed=False):
        progress(done, total, stage=f"{name}: {stage}" if stage else name, frame=frame, failed=failed)
    return step_progress


# ---- products: whatever the take's tracks and clouds allow ----------------------------------------
@dataclass
class ProductsJobConfig(JobOptions):
    """`products` on any take: the canopy products' options and the system products' options."""
    what = "products"
    canopy: dict | None = None
    system: dict | None = None


KIND_WORDS = {UPLOOK: "an uplook camera take", GROUND: "a ground gimbal camera take",
              PAYLOAD_CAMERA: "a payload upward camera take"}
# the products options and the one kind of take each group applies to: (kind, its words, why),
# and what the other kinds have instead
_PRODUCTS_GROUPS = {
    "canopy": (UPLOOK, "uplook camera takes",
               "the canopy products, area, tilt about the pivot, velocities, skirt, profile and the silhouette "
               "area, come from the uplook cameras' point clouds"),
    "system": (GROUND, "ground gimbal camera takes",
               "swing frequency, plumb angle and angle of attack come from the ground gimbal cameras' canopy and "
               "payload tracks (TSPI)"),
}
_PRODUCTS_INSTEAD = {
    UPLOOK: "its products come from its point clouds; it has no ground-camera tracks",
    GROUND: "its products (swing, plumb angle, angle of attack) come from TSPI, the ground cameras' canopy and "
            "payload tracks; it has no point clouds",
    PAYLOAD_CAMERA: "its products are the plots of the canopy-relative track of the payload's upward camera; it "
                    "has no point clouds and no ground-camera tracks",
}
_ANY_KIND = {("canopy", "report")}          # report.html is written for every take


def check_products_options(take: Take, canopy=(), system=(), name: Callable[[str, str], str] | None = None) -> None:
    """Refuse the products options given for a take whose kind has no use for them (they would
    be ignored without a word): the canopy products' options (all but report) apply to uplook
    takes, the system products' options to ground gimbal camera takes. canopy, system: the names
    of the options given (the keys of ProductsJobConfig's dicts); name(group, key): how the
    caller's front door calls an option (default: "canopy option 'pivot'")."""
    kind = take_kind(take)
    name = name or (lambda group, key: f"{group} option {key!r}")
    for group, keys in (("canopy", canopy), ("system", system)):
        applies, takes, why = _PRODUCTS_GROUPS[group]
        refused = [name(group, k) for k in keys if (group, k) not in _ANY_KIND]
        if kind == applies or not refused:
            continue
        verb = "applies" if len(refused) == 1 else "apply"
        raise InputError(f"{', '.join(refused)} {verb} to {takes} ({why}); "
                         f"{take.root} is {KIND_WORDS[kind]}: {_PRODUCTS_INSTEAD[kind]}",
                         fix=f"leave {'it' if len(refused) == 1 else 'them'} out for this take")


def run_products(take: Take, config: ProductsJobConfig | None = None, progress=None) -> dict:
    """Paper 000's systems (ground cameras' canopy and payload tracks: swing, plumb, angle of
    attack; the payload camera's canopy-relative track: its plots), then the canopy products
    from the clouds. Without clouds the report is written alone. {"system", "canopy_relative",
    "canopy", "report"}: each a summary or None. Options the take's kind has no use for are
    refused (check_products_options)."""
    from .products.system_products_job import has_system_tracks

    config = config or ProductsJobConfig()
    check_products_options(take, config.canopy or {}, config.system or {})
    canopy_options = dict(config.canopy or {})
    out = {"system": None, "canopy_relative": None, "canopy": None, "report": None}
    if has_system_tracks(take):
        out["system"] = run_job("system-products", take, config.system, progress)
    if (take.paths.tracks / "canopy_relative.csv").is_file():
        out["canopy_relative"] = run_job("canopy-relative-products", take, None, progress)
    if (out["system"] or out["canopy_relative"]) and not take.paths.clouds.is_dir():
        if canopy_options.get("report", True):
            out["report"] = run_job("report", take, {"make_plots": False})["report"]
        return out
    out["canopy"] = run_job("canopy-products", take, canopy_options, progress)
    out["report"] = out["canopy"].get("report")
    return out
