"""The few bpy API differences between the Blender versions ChuteScope runs in: 4.2+ (5.0 is
the reference, where it is an extension) and Debian's 3.4 (a legacy add-on). Everything else
in the add-on uses API common to both."""
from __future__ import annotations

import bpy

# Blender 4.0 replaced a node group's inputs/outputs collections by `interface`
NODE_INTERFACE = hasattr(bpy.types, "NodeTreeInterface")


def set_principal_point_px(tracking_camera, xy) -> None:
    """The movie clip camera's principal point in pixels (3.5 renamed `principal`)."""
    if hasattr(tracking_camera, "principal_point_pixels"):
        tracking_camera.principal_point_pixels = xy
    else:
        tracking_camera.principal = xy


def clear_group_sockets(ng) -> None:
    if NODE_INTERFACE:
        ng.interface.clear()
    else:
        ng.inputs.clear()
        ng.outputs.clear()


def new_group_socket(ng, name: str, in_out: str, socket_type: str):
    """A node group socket (in_out 'INPUT' or 'OUTPUT'): the interface item, or the 3.x socket
    (both carry default_value, min_value, max_value and description)."""
    if NODE_INTERFACE:
        return ng.interface.new_socket(name, in_out=in_out, socket_type=socket_type)
    sockets = ng.inputs if in_out == "INPUT" else ng.outputs
    return sockets.new(socket_type, name)


def group_input_identifiers(ng) -> dict[str, str]:
    """Input socket name -> identifier (the key of a Geometry Nodes modifier's input values)."""
    if NODE_INTERFACE:
        return {item.name: item.identifier for item in ng.interface.items_tree
                if item.item_type == "SOCKET" and item.in_out == "INPUT"}
    return {sock.name: sock.identifier for sock in ng.inputs}


def show_behind_the_scene(background_image) -> None:
    """A camera background (the footage) behind the 3D content. Blender 3.4 does not draw a
    background at depth BACK in the viewport (seen under Xvfb, for clips and images alike): there
    it is drawn in front, three-quarters opaque, so the points and empties show through."""
    if bpy.app.version >= (4, 2, 0):
        background_image.display_depth, background_image.alpha = "BACK", 1.0
    else:
        background_image.display_depth, background_image.alpha = "FRONT", 0.75


def socket(sockets, name: str):
    """The socket `name` of a node that is in use. Blender 3.x nodes with a data type carry one
    socket of that name per type (Named Attribute's "Attribute", Store Named Attribute's
    "Value") and hide the others; 4.0+ has one."""
    matching = [s for s in sockets if s.name == name]
    return next((s for s in matching if s.enabled), matching[0])


def drop_multiprocessing_main_alias() -> None:
    """Import multiprocessing now and drop the `__mp_main__` alias it makes of `__main__`.

    Blender runs a `--python` script in a temporary `__main__` module that it frees when the
    script ends; an alias made while the script ran (the first worker pool of a job started
    from it) is then dangling, and Blender 3.4's add-on shutdown crashes reading it. The
    parent process never needs the alias (it lets a child's `__main__` objects unpickle)."""
    import multiprocessing  # noqa: F401  (importing it is what makes the alias)
    import sys

    sys.modules.pop("__mp_main__", None)


def point_worker_processes_at_blenders_python() -> None:
    """Spawn worker processes with an interpreter whose standard library is Blender's own.

    A Blender built against the system Python (Debian's 3.4) reports sys.executable as the
    first python3.11 on PATH, which may be another installation (pyenv): its workers would
    mix two standard libraries and die unpickling their first frame. Blender's own builds and
    the bpy module report an interpreter under sys.prefix, and are left alone."""
    import multiprocessing
    import os
    import sys

    if os.path.abspath(sys.executable or "").startswith(os.path.abspath(sys.prefix) + os.sep):
        return
    candidate = os.path.join(sys.prefix, "bin", f"python{sys.version_info.major}.{sys.version_info.minor}")
    if os.access(candidate, os.X_OK):
        multiprocessing.set_executable(candidate)
