"""The jobs Blender's operators run, as functions of plain values (paths, numbers, dicts) and a
progress callback: they are pickled by reference into the job's own process
(core/job_process.py), which loads the take itself. Each imports its core module when called."""
from __future__ import annotations


def reconstruct(take_root: str, frames, workers, scheduler, config, progress=None):
    from .reconstruct_job import run_reconstruction

    return run_reconstruction(take_root, frames=frames, workers=workers, scheduler=scheduler, config=config,
                              progress=progress)


def calibrate(take_file: str, model: str, workers: int | None = None, progress=None):
    from .calibration_job import run_calibration
    from .take import load_take

    take = load_take(take_file)
    return run_calibration(take.analysis_dir / "calibration", take.calibration_board,
                           {n: str(p) for n, p in take.calibration_sources.items()},
                           timestamps={n: str(p) for n, p in take.calibration_timestamps.items()} or None,
                           model=model, workers=workers, progress=progress)


def track_vent(take_file: str, start, config: dict, progress=None):
    from .take import load_take
    from .track_job import TrackConfig, run_tracking

    return run_tracking(load_take(take_file), target="vent", start=start, config=TrackConfig.from_dict(config),
                        progress=progress)


def track_system(take_file: str, start, max_reproj_px: float, progress=None):
    from .system_track_job import SystemTrackConfig, run_system_tracking
    from .take import load_take

    config = SystemTrackConfig(middle=start, max_reproj_px=max_reproj_px)
    return run_system_tracking(load_take(take_file), config=config, progress=progress)


def track_canopy_relative(take_file: str, progress=None):
    from .canopy_relative_job import run_canopy_relative
    from .take import load_take

    return run_canopy_relative(load_take(take_file), progress=progress)


def products(take_file: str, config: dict, progress=None):
    from .products_job import ProductsConfig, run_products
    from .take import load_take

    return run_products(load_take(take_file), ProductsConfig.from_dict(config), progress=progress)


def fea_overlay(take_file: str, mesh_path: str, units: str, align: str, kind: str, progress=None):
    from .fea_overlay import prepare_overlay
    from .take import load_take

    return prepare_overlay(load_take(take_file), mesh_path, units=units, align=align, kind=kind, progress=progress)


def export_clouds(clouds_dir: str, out_dir: str, frames: list[int], world_frame: str, progress=None):
    from .ply_export import export_clouds as export

    return [str(p) for p in export(clouds_dir, out_dir, frames=frames, world_frame=world_frame, progress=progress)]
