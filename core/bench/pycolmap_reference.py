"""The reference our own reconstruction is benchmarked against: the same work done by
pycolmap's generic pipeline for ONE synchronized frame set of N calibrated cameras.

    run_pycolmap_reference(images, rig, workdir, *, max_features=None, num_threads=2) -> dict

Stages (all files stay in workdir):

 1. features: the images are written as PNG to workdir/images/<camera>.png and
    pycolmap.extract_features(workdir/database.db, workdir/images, image_names=rig order,
    camera_mode=PER_IMAGE, reader_options camera_model OPENCV, extraction_options SIFT on the
    CPU, sift.max_num_features = max_features or pycolmap's default 8192), device=cpu.
    Then every database camera is overwritten with the KNOWN intrinsics of its rig camera
    (OPENCV, or FULL_OPENCV when k3..k6 are not all zero; principal point +0.5 px, as
    rig_formats/colmap_text.py converts) and has_prior_focal_length = True, so that
    geometric verification knows the calibration.
 2. matching: pycolmap.match_exhaustive(database, FeatureMatchingOptions(SIFT brute force,
    CPU, defaults), ExhaustivePairingOptions(), TwoViewGeometryOptions() defaults),
    device=cpu — pycolmap's default geometric verification.
 3. triangulation: a pycolmap.Reconstruction built from the database's own rig, frame,
    camera and image ids (one trivial rig per camera, one frame per image, as extraction
    wrote them) with the known poses (cam_from_world = [R | t], x_cam = R X_world + t), then
    pycolmap.triangulate_points(reconstruction, database, images, workdir/sparse,
    clear_points=True, options=IncrementalPipelineOptions(...), refine_intrinsics=False):
    COLMAP's point_triangulator, poses and intrinsics held fixed.

The triangulation options are pycolmap's defaults except two, both keyword arguments:
 * min_tri_angle_deg (triangulation.min_angle and mapper.filter_min_tri_angle, 1.5 deg in
   pycolmap): a ring rig with 0.5 m baselines sees a canopy 45 m away under about 0.65 deg,
   so COLMAP's default rejects every point; MIN_TRI_ANGLE_DEG = 0.1 deg here.
 * ignore_two_view_tracks (triangulation.ignore_two_view_tracks, True in pycolmap): with
   three cameras a point seen by two of them is a full measurement, and our reconstruction
   keeps such points, so they are kept here too (False); True drops about 70 % of them.

The result's points are in the rig's world frame; its reprojection errors are computed by
projecting the points with our own Camera.project against the observations, converted back
to our pixel convention (first pixel centre at (0, 0)).
"""
from __future__ import annotations

import time
from itertools import combinations
from pathlib import Path

import numpy as np

from ..geometry.camera import Camera, Rig
from ..errors import InputError
from ..geometry.rig_formats.colmap_text import PIXEL_CENTRE

MIN_TRI_ANGLE_DEG = 0.1
IGNORE_TWO_VIEW_TRACKS = False
DATABASE = "database.db"
IMAGES = "images"
SPARSE = "sparse"


def _colmap_model(cam: Camera) -> tuple[str, list[float]]:
    """Our camera -> (COLMAP model name, params) in COLMAP's pixel convention."""
    if cam.skew != 0:
        raise InputError(f"camera matrix has skew K[0,1] = {cam.skew}, which COLMAP cannot model",
                         camera=cam.name, fix="give a calibration without skew")
    d = cam.dist8
    params = [cam.fx, cam.fy, cam.cx + PIXEL_CENTRE, cam.cy + PIXEL_CENTRE]
    if np.any(d[4:] != 0):
        return "FULL_OPENCV", params + [float(v) for v in d]
    return "OPENCV", params + [float(v) for v in d[:4]]


def _check_inputs(images: dict, rig: Rig, workdir: Path) -> None:
    if not isinstance(images, dict):
        raise InputError(f"images must be a dict camera name -> image, got {type(images).__name__}",
                         fix="give {camera name: uint8 HxW array} for every rig camera")
    rig.validate()
    if len(rig) < 2:
        raise InputError(f"the rig has {len(rig)} camera(s); triangulation needs at least two", path=rig.source,
                         fix="give a rig of two or more cameras")
    missing = [n for n in rig.names if n not in images]
    extra = [str(n) for n in images if n not in rig.names]
    if missing or extra:
        parts = []
        if missing:
            parts.append("no image for camera(s) " + ", ".join(missing))
        if extra:
            parts.append("image(s) for camera(s) " + ", ".join(extra) + " that the rig does not have")
        raise InputError("the images do not match the rig's cameras: " + "; ".join(parts), path=rig.source,
                         fix="give exactly one image per rig camera, keyed by the camera names "
                             + ", ".join(rig.names))
    for cam in rig.cameras:
        if cam.name != Path(cam.name).name or cam.name in ("", ".", "..") or any(c in cam.name for c in "/\\"):
            raise InputError(f"camera name {cam.name!r} cannot be an image file name", camera=cam.name,
                             fix="rename the camera without slashes")
        _colmap_model(cam)  # refuses skew before any work is done
        img = np.asarray(images[cam.name])
        if img.dtype != np.uint8 or img.ndim != 2:
            raise InputError(f"image is {img.dtype} with shape {img.shape}; an 8-bit greyscale image "
                             f"(uint8, H x W) is needed", camera=cam.name,
                             fix="convert the frame to uint8 greyscale first")
        if img.shape != (cam.height, cam.width):
            raise InputError(f"image is {img.shape[1]}x{img.shape[0]} pixels but the calibration is for "
                             f"{cam.width}x{cam.height}", camera=cam.name, path=rig.source,
                             fix="give the frame the calibration was made for (same resolution)")
    workdir = Path(workdir)
    if workdir.exists() and not workdir.is_dir():
        raise InputError("workdir is not a folder", path=workdir, fix="give a new or empty folder")
    for leftover in (DATABASE, IMAGES, SPARSE):
        if (workdir / leftover).exists():
            raise InputError(f"workdir already holds {leftover} from an earlier run; pycolmap would reuse "
                             f"its stale contents", path=workdir / leftover,
                             fix="give a new or empty folder for every run")


def _write_images(images: dict, rig: Rig, image_dir: Path) -> list[str]:
    import cv2

    image_dir.mkdir(parents=True, exist_ok=True)
    names = []
    for cam in rig.cameras:
        name = f"{cam.name}.png"
        path = image_dir / name
        if not cv2.imwrite(str(path), np.ascontiguousarray(images[cam.name])):
            raise InputError("cannot write the image", path=path, camera=cam.name,
                             fix="choose a workdir you can write to")
        names.append(name)
    return names


def run_pycolmap_reference(images: dict[str, np.ndarray], rig: Rig, workdir: Path, *,
                           max_features: int | None = None, num_threads: int = 2,
                           min_tri_angle_deg: float = MIN_TRI_ANGLE_DEG,
                           ignore_two_view_tracks: bool = IGNORE_TWO_VIEW_TRACKS) -> dict:
    """Features, exhaustive matching and triangulation with the known cameras, by pycolmap.

    Returns {"timings": {"features", "matching", "triangulation", "total"} (seconds),
    "n_features": {camera: keypoints}, "n_matches": {(camera_a, camera_b): verified inlier
    matches} for every pair in rig order, "points_xyz" (n,3) in the rig's world frame,
    "track_length" (n,), "reproj_px" (n,) mean reprojection error per point by our
    Camera.project, "n_points"}."""
    import pycolmap

    t_start = time.perf_counter()
    workdir = Path(workdir).expanduser()
    _check_inputs(images, rig, workdir)
    if max_features is not None and (isinstance(max_features, bool) or int(max_features) != max_features
                                     or max_features < 1):
        raise InputError(f"max_features must be a whole number >= 1 or None, got {max_features!r}",
                         fix="give e.g. max_features=8192, or None for pycolmap's default")
    if isinstance(num_threads, bool) or int(num_threads) != num_threads or num_threads < 1:
        raise InputError(f"num_threads must be a whole number >= 1, got {num_threads!r}", fix="give e.g. 2")
    num_threads = int(num_threads)
    image_dir, database_path, sparse_dir = workdir / IMAGES, workdir / DATABASE, workdir / SPARSE
    image_names = _write_images(images, rig, image_dir)
    cam_of_image = {f"{c.name}.png": c for c in rig.cameras}
    timings: dict[str, float] = {}

    # ---- 1. features ---------------------------------------------------------------------
    t0 = time.perf_counter()
    reader = pycolmap.ImageReaderOptions()
    reader.camera_model = "OPENCV"
    extraction = pycolmap.FeatureExtractionOptions()
    extraction.type = pycolmap.FeatureExtractorType.SIFT
    extraction.use_gpu = False
    extraction.num_threads = num_threads
    if max_features is not None:
        extraction.sift.max_num_features = int(max_features)
    pycolmap.extract_features(database_path, image_dir, image_names=image_names,
                              camera_mode=pycolmap.CameraMode.PER_IMAGE, reader_options=reader,
                              extraction_options=extraction, device=pycolmap.Device.cpu)
    with pycolmap.Database.open(database_path) as db:
        db_images = {img.name: img for img in db.read_all_images()}
        if sorted(db_images) != sorted(image_names):
            raise InputError(f"pycolmap registered images {sorted(db_images)}, expected {image_names}",
                             path=database_path, fix="check that the images could be read")
        for name, img in db_images.items():
            cam = cam_of_image[name]
            model, params = _colmap_model(cam)
            db_cam = db.read_camera(img.camera_id)
            known = pycolmap.Camera(model=model, width=cam.width, height=cam.height, params=params,
                                    camera_id=img.camera_id)
            known.has_prior_focal_length = True
            if (db_cam.width, db_cam.height) != (cam.width, cam.height):
                raise InputError(f"pycolmap read the image as {db_cam.width}x{db_cam.height}", camera=cam.name,
                                 path=image_dir / name, fix="give images of the calibrated size")
            db.update_camera(known)
        n_features = {cam_of_image[n].name: int(db.num_keypoints_for_image(db_images[n].image_id))
                      for n in image_names}
    timings["features"] = time.perf_counter() - t0

    # ---- 2. matching + geometric verification ------------------------------------------------
    t0 = time.perf_counter()
    matching = pycolmap.FeatureMatchingOptions()
    matching.use_gpu = False
    matching.num_threads = num_threads
    pycolmap.match_exhaustive(database_path, matching_options=matching,
                              pairing_options=pycolmap.ExhaustivePairingOptions(),
                              verification_options=pycolmap.TwoViewGeometryOptions(),
                              device=pycolmap.Device.cpu)
    name_of_id = {img.image_id: cam_of_image[n].name for n, img in db_images.items()}
    n_matches = {(a, b): 0 for a, b in combinations(rig.names, 2)}
    with pycolmap.Database.open(database_path) as db:
        pair_ids, geometries = db.read_two_view_geometries()
        for pair_id, tvg in zip(pair_ids, geometries):
            id1, id2 = pycolmap.pair_id_to_image_pair(pair_id)
            a, b = name_of_id[id1], name_of_id[id2]
            key = (a, b) if (a, b) in n_matches else (b, a)
            n_matches[key] = int(len(tvg.inlier_matches))
        db_rigs = list(db.read_all_rigs())
        db_frames = list(db.read_all_frames())
        db_cameras = list(db.read_all_cameras())
        db_images = {img.name: img for img in db.read_all_images()}
    timings["matching"] = time.perf_counter() - t0

    # ---- 3. triangulation with the known cameras and poses ------------------------------------
    t0 = time.perf_counter()
    rec = pycolmap.Reconstruction()
    for camera in db_cameras:
        rec.add_camera(camera)
    rigs = {}
    for db_rig in db_rigs:
        rec.add_rig(db_rig)
        rigs[db_rig.rig_id] = db_rig
    frame_of_image = {}
    for frame in db_frames:
        for data_id in frame.image_ids:
            frame_of_image[data_id.id] = frame
    for name, img in db_images.items():
        cam = cam_of_image[name]
        frame = frame_of_image.get(img.image_id)
        if frame is None:
            raise InputError(f"the database gives image {name} no frame", path=database_path,
                             fix="report this: pycolmap's feature extraction wrote an unexpected database")
        db_rig = rigs[frame.rig_id]
        if db_rig.num_sensors() != 1 or db_rig.ref_sensor_id.id != img.camera_id or len(frame.image_ids) != 1:
            raise InputError(f"the database puts image {name} in a rig or frame of several sensors",
                             path=database_path, fix="report this: extraction should write one trivial rig "
                                                     "per camera and one frame per image")
        # trivial rig: the camera is the rig's reference sensor, so rig_from_world = cam_from_world
        frame.rig_from_world = pycolmap.Rigid3d(np.hstack([cam.R, cam.t[:, None]]))
        rec.add_frame(frame)
        rec.add_image(pycolmap.Image(name=name, camera_id=img.camera_id, image_id=img.image_id,
                                     frame_id=img.frame_id))
        if img.frame_id not in set(rec.reg_frame_ids()):
            rec.register_frame(img.frame_id)
    options = pycolmap.IncrementalPipelineOptions()
    options.num_threads = num_threads
    options.triangulation.min_angle = float(min_tri_angle_deg)
    options.mapper.filter_min_tri_angle = float(min_tri_angle_deg)
    options.triangulation.ignore_two_view_tracks = bool(ignore_two_view_tracks)
    rec = pycolmap.triangulate_points(rec, database_path, image_dir, sparse_dir, clear_points=True,
                                      options=options, refine_intrinsics=False)
    timings["triangulation"] = time.perf_counter() - t0

    # ---- results in our conventions -------------------------------------------------------
    cam_of_id = {img.image_id: cam_of_image[img.name] for img in rec.images.values()}
    ids = sorted(rec.points3D.keys())
    xyz = np.zeros((len(ids), 3))
    track_length = np.zeros(len(ids), dtype=int)
    reproj = np.zeros(len(ids))
    for i, pid in enumerate(ids):
        point = rec.points3D[pid]
        xyz[i] = point.xyz
        elements = point.track.elements
        track_length[i] = len(elements)
        errs = []
        for el in elements:
            image = rec.images[el.image_id]
            uv_obs = np.asarray(image.points2D[el.point2D_idx].xy, dtype=float) - PIXEL_CENTRE
            uv = cam_of_id[el.image_id].project(xyz[i][None])[0]
            errs.append(float(np.linalg.norm(uv - uv_obs)))
        reproj[i] = np.mean(errs) if errs else np.nan
    timings["total"] = time.perf_counter() - t_start
    return {"timings": timings, "n_features": n_features, "n_matches": n_matches, "points_xyz": xyz,
            "track_length": track_length, "reproj_px": reproj, "n_points": len(ids)}
