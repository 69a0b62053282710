"""Geometry Nodes building blocks shared by the animated geometry (point clouds, skirt
contours): every frame's elements live in one mesh with an INT `frame` attribute, and a
selection keeps those of the current frame and the few before it."""
from __future__ import annotations

from .compat import clear_group_sockets, group_input_identifiers, new_group_socket, socket


def geometry_node_group(name: str, version: int):
    """(node group, up to date): the group `name` as saved when its version stamp is `version`,
    else emptied down to its Geometry input and output, to be built again by the caller (who
    stamps it)."""
    import bpy

    ng = bpy.data.node_groups.get(name)
    if ng is not None and ng.get("chutescope_version") == version:
        return ng, True
    if ng is None:
        ng = bpy.data.node_groups.new(name, "GeometryNodeTree")
    ng.nodes.clear()
    clear_group_sockets(ng)
    new_group_socket(ng, "Geometry", "INPUT", "NodeSocketGeometry")
    new_group_socket(ng, "Geometry", "OUTPUT", "NodeSocketGeometry")
    return ng, False


def input_identifiers(ng) -> dict[str, str]:
    """Input socket name -> identifier (the key of a Geometry Nodes modifier's input values)."""
    return group_input_identifiers(ng)


def group_input(ng, name, socket_type, default, *, min_value=None, max_value=None, subtype=None, description=""):
    """A node group input socket with its default and limits."""
    sock = new_group_socket(ng, name, "INPUT", socket_type)
    sock.default_value = default
    if min_value is not None:
        sock.min_value = min_value
    if max_value is not None:
        sock.max_value = max_value
    if subtype is not None:
        try:
            sock.subtype = subtype
        except (AttributeError, TypeError):  # read-only in some 4.x releases: cosmetic only
            pass
    sock.description = description
    return sock


def named_attribute(nodes, name: str, data_type: str, location):
    node = nodes.new("GeometryNodeInputNamedAttribute")
    node.data_type = data_type
    node.inputs["Name"].default_value = name
    node.location = location
    return node


def attribute_output(named_attribute_node):
    """The Named Attribute node's output of its data type."""
    return socket(named_attribute_node.outputs, "Attribute")


def indexed_value(nodes, links, index_socket, value_sockets, location):
    """The float socket value_sockets[index]: the sum of value_i * (index == i), built from
    nodes every supported Blender has (Index Switch is 4.1+)."""
    x, y = location
    total = None
    for i, value in enumerate(value_sockets):
        is_i = nodes.new("FunctionNodeCompare")
        is_i.data_type, is_i.operation = "INT", "EQUAL"
        is_i.location = (x, y - 160 * i)
        links.new(index_socket, is_i.inputs[2])  # the INT A, B pair: after the FLOAT pair, before the VECTOR one
        is_i.inputs[3].default_value = i
        term = nodes.new("ShaderNodeMath")
        term.operation = "MULTIPLY"
        term.location = (x + 180, y - 160 * i)
        links.new(value, term.inputs[0])
        links.new(is_i.outputs[0], term.inputs[1])
        if total is None:
            total = term.outputs[0]
            continue
        add = nodes.new("ShaderNodeMath")
        add.operation = "ADD"
        add.location = (x + 360, y - 160 * i)
        links.new(total, add.inputs[0])
        links.new(term.outputs[0], add.inputs[1])
        total = add.outputs[0]
    return total


def trailing_frames_selection(nodes, links, trailing_frames_socket):
    """The boolean socket 0 <= round(scene frame) - frame < Trailing Frames."""
    time = nodes.new("GeometryNodeInputSceneTime")
    time.location = (-1000, 300)
    current = nodes.new("ShaderNodeMath")
    current.operation = "ROUND"
    current.location = (-800, 300)
    links.new(time.outputs["Frame"], current.inputs[0])
    frame = named_attribute(nodes, "frame", "INT", (-800, 500))
    age = nodes.new("ShaderNodeMath")
    age.operation = "SUBTRACT"
    age.location = (-600, 400)
    links.new(current.outputs[0], age.inputs[0])
    links.new(attribute_output(frame), age.inputs[1])
    not_future = nodes.new("FunctionNodeCompare")
    not_future.data_type, not_future.operation = "FLOAT", "GREATER_EQUAL"
    not_future.location = (-400, 500)
    links.new(age.outputs[0], not_future.inputs["A"])
    not_future.inputs["B"].default_value = 0.0
    in_window = nodes.new("FunctionNodeCompare")
    in_window.data_type, in_window.operation = "FLOAT", "LESS_THAN"
    in_window.location = (-400, 300)
    links.new(age.outputs[0], in_window.inputs["A"])
    links.new(trailing_frames_socket, in_window.inputs["B"])
    keep = nodes.new("FunctionNodeBooleanMath")
    keep.operation = "AND"
    keep.location = (-200, 400)
    links.new(not_future.outputs[0], keep.inputs[0])
    links.new(in_window.outputs[0], keep.inputs[1])
    return keep.outputs[0]


VIRIDIS_STOPS = ((0.0, (0.267, 0.005, 0.329, 1)), (0.25, (0.229, 0.322, 0.546, 1)), (0.5, (0.128, 0.567, 0.551, 1)),
                 (0.75, (0.369, 0.789, 0.383, 1)), (1.0, (0.993, 0.906, 0.144, 1)))


def attribute_material(name: str, attribute: str, version: int, solid_colour, *, ramp_stops=None):
    """An unlit material showing a geometry attribute: its colour as it is, or (ramp_stops) a
    0..1 value through a colour ramp. Rebuilt only when `version` changes, so a saved .blend
    keeps the user's edits otherwise."""
    import bpy

    mat = bpy.data.materials.get(name)
    if mat is not None and mat.get("chutescope_version") == version:
        return mat
    if mat is None:
        mat = bpy.data.materials.new(name)
    if mat.node_tree is None:  # Blender < 5.0 creates materials without nodes
        mat.use_nodes = True
    nt = mat.node_tree
    nt.nodes.clear()
    attr = nt.nodes.new("ShaderNodeAttribute")
    attr.attribute_type = "GEOMETRY"
    attr.attribute_name = attribute
    attr.location = (-600, 0)
    emission = nt.nodes.new("ShaderNodeEmission")
    emission.location = (-50, 0)
    out = nt.nodes.new("ShaderNodeOutputMaterial")
    out.location = (200, 0)
    colour = attr.outputs["Color"]
    if ramp_stops:
        ramp = nt.nodes.new("ShaderNodeValToRGB")
        ramp.location = (-350, 0)
        elements = ramp.color_ramp.elements  # a new ramp has two stops, at 0 and 1
        elements[0].position, elements[0].color = ramp_stops[0]
        elements[-1].position, elements[-1].color = ramp_stops[-1]
        for pos, c in ramp_stops[1:-1]:
            elements.new(pos).color = c
        nt.links.new(attr.outputs["Fac"], ramp.inputs["Fac"])
        colour = ramp.outputs["Color"]
    nt.links.new(colour, emission.inputs["Color"])
    nt.links.new(emission.outputs["Emission"], out.inputs["Surface"])
    mat.diffuse_color = solid_colour  # solid view
    mat["chutescope_version"] = version
    return mat


def colour_points_and_output(nodes, links, gin, gout, points_socket, value_socket, colour_attribute: str, material):
    """The tail of a coloured point display: value normalised to 0..1 between the group's
    Color Min and Color Max inputs, stored on the points as `colour_attribute` (which the
    material's ramp reads), the material set, and the points sent to the group output."""
    normalise = nodes.new("ShaderNodeMapRange")
    normalise.data_type = "FLOAT"
    normalise.clamp = True
    normalise.location = (250, -250)
    links.new(value_socket, normalise.inputs["Value"])
    links.new(gin.outputs["Color Min"], normalise.inputs["From Min"])
    links.new(gin.outputs["Color Max"], normalise.inputs["From Max"])
    store = nodes.new("GeometryNodeStoreNamedAttribute")
    store.data_type, store.domain = "FLOAT", "POINT"
    store.inputs["Name"].default_value = colour_attribute
    store.location = (450, 100)
    links.new(points_socket, store.inputs["Geometry"])
    links.new(normalise.outputs["Result"], socket(store.inputs, "Value"))
    set_material = nodes.new("GeometryNodeSetMaterial")
    set_material.inputs["Material"].default_value = material
    set_material.location = (680, 100)
    links.new(store.outputs["Geometry"], set_material.inputs["Geometry"])
    links.new(set_material.outputs["Geometry"], gout.inputs[0])


def frame_points(nodes, links):
    """(group input, group output, Mesh to Points node): the vertices of the current frame and
    the Trailing Frames before it turned into points of the group's Point Radius; the head of
    a coloured point display (colour_points_and_output is its tail)."""
    gin = nodes.new("NodeGroupInput")
    gin.location = (-1000, 0)
    gout = nodes.new("NodeGroupOutput")
    gout.location = (900, 0)
    # the trailing window: 0 <= round(scene frame) - frame < Trailing Frames
    keep = trailing_frames_selection(nodes, links, gin.outputs["Trailing Frames"])
    to_points = nodes.new("GeometryNodeMeshToPoints")
    to_points.mode = "VERTICES"
    to_points.location = (0, 100)
    links.new(gin.outputs["Geometry"], to_points.inputs["Mesh"])
    links.new(keep, to_points.inputs["Selection"])
    links.new(gin.outputs["Point Radius"], to_points.inputs["Radius"])
    return gin, gout, to_points
