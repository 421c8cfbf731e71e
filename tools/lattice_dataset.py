"""Makes a lattice deformation dataset for `physsplat bench lattice` from any mesh, with Blender.

The layout is that of ../shared/data/lattice/<object>/ (its README describes it): NeRF-synthetic
training views of the undeformed object, test views of it at rest and deformed by each lattice
operator (the same cameras for every operator), the lattices as lattice_<op>.json in world
coordinates, the mesh before and after Blender's deformation (mesh_<op>.ply, vertex for vertex)
and meta.json with how it was made.

Needs the `bpy` package (Blender 4.5 LTS as a Python module, Python 3.11):
    python3.11 -m venv bpyenv && bpyenv/bin/pip install bpy==4.5.*
    bpyenv/bin/python tools/lattice_dataset.py MESH --out DATASET [options]

MESH is an .obj, .ply, .gltf or .glb file, or `suzanne` for Blender's monkey. The mesh is centred
and scaled so its longest side is --size; the lattice boxes it with --margin on every side, with
--lattice nodes along x, y, z (z is the long axis the operators act along; --up-axis says which
of the mesh's axes becomes z). Operators (--ops):
    rest   the lattice unchanged (a reconstruction baseline)
    bend   a symmetric C-bend of the lattice's z range by --bend-deg towards +y, about the x axis:
           arc centre at (y = L / theta, z = z_mid), L = z_max - z_min; the plane y = 0 keeps its
           length
    twist  a rotation about the z axis through x = y = 0 by --twist-deg * (z - z_min) / L,
           the bottom fixed
Shading (--shading): `emission` (colour alone, no lighting: the ground truth differs from the rest
state by the deformation alone) or `lit` (a grey sky and a sun, a glossy material of roughness
0.35: view-dependent, and shading that changes under deformation). The texture is a Voronoi
pattern of colours with dark cell borders (--edge wide) on the mesh's undeformed coordinates, so
it stays on the surface when the lattice deforms the mesh.

--no-render writes only the lattices, meshes and meta.json (what a lattice-map test needs).
"""

import argparse
import json
import math
import os
import random
import struct
import sys
import time

import bpy
from mathutils import Matrix, Vector

INTERPOLATIONS = ("KEY_LINEAR", "KEY_CARDINAL", "KEY_CATMULL_ROM", "KEY_BSPLINE")
OPS = ("rest", "bend", "twist")


def parse_args(argv):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("mesh", help="an .obj, .ply, .gltf or .glb file, or `suzanne`")
    p.add_argument("--out", required=True, help="the dataset folder to write")
    p.add_argument("--name", help="the object's name in meta.json (default: the mesh file's)")
    p.add_argument("--res", type=int, default=200, help="image width and height in pixels")
    p.add_argument("--samples", type=int, help="Cycles samples (default 32, lit 48)")
    p.add_argument("--n-train", type=int, default=100)
    p.add_argument("--n-test", type=int, default=100)
    p.add_argument("--ops", default="rest,bend,twist", help="comma-separated, of rest, bend, twist")
    p.add_argument("--lattice", default="4,4,10", help="nodes along x,y,z (each at least 2)")
    p.add_argument("--interp", default="KEY_LINEAR", help=f"one of {', '.join(INTERPOLATIONS)}")
    p.add_argument("--bend-deg", type=float, default=90.0)
    p.add_argument("--twist-deg", type=float, default=90.0)
    p.add_argument("--size", type=float, default=1.9, help="the mesh's longest side after scaling")
    p.add_argument(
        "--subdivide", type=int, help="subdivision levels applied to the mesh (suzanne: 2, else 0)"
    )
    p.add_argument(
        "--up-axis",
        default="z",
        choices=["x", "y", "z"],
        help="the mesh's long axis as Blender imports it (OBJ and glTF are Y-up files: Blender "
        "turns their y into z and their z into -y)",
    )
    p.add_argument("--margin", type=float, default=0.04, help="lattice margin around the mesh")
    p.add_argument("--shading", default="emission", choices=["emission", "lit"])
    p.add_argument("--edge", type=float, default=0.025, help="width of the texture's dark borders")
    p.add_argument("--seed", type=int, default=0, help="the texture's colours")
    p.add_argument("--threads", type=int, default=0, help="render threads (0: all)")
    p.add_argument("--no-render", action="store_true")
    a = p.parse_args(argv)
    fail = lambda m: p.error(m)  # exits 2 with the usage line
    if a.interp not in INTERPOLATIONS:
        fail(f"--interp {a.interp}: use one of {', '.join(INTERPOLATIONS)}")
    raw = a.lattice
    try:
        a.lattice = [int(n) for n in raw.split(",")]
    except ValueError:
        fail(f"--lattice {raw}: give three node counts, e.g. 4,4,10")
    if len(a.lattice) != 3 or min(a.lattice) < 2 or max(a.lattice) > 64:
        fail(f"--lattice {raw}: three node counts from 2 to 64, e.g. 4,4,10")
    a.ops = [op for op in a.ops.split(",") if op]
    for op in a.ops:
        if op not in OPS:
            fail(f"--ops: unknown operator `{op}`; use rest, bend, twist")
    if not a.ops:
        fail("--ops: give at least one operator")
    if a.res < 8 or a.n_train < 1 or a.n_test < 1:
        fail("--res must be at least 8, --n-train and --n-test at least 1")
    if not (0 < abs(a.bend_deg) < 360):
        fail(f"--bend-deg {a.bend_deg}: a non-zero angle below 360")
    if a.size <= 0 or a.margin < 0 or a.edge < 0:
        fail("--size must be positive, --margin and --edge not negative")
    if a.subdivide is None:
        a.subdivide = 2 if a.mesh == "suzanne" else 0
    if not 0 <= a.subdivide <= 4:
        fail(f"--subdivide {a.subdivide}: from 0 to 4 levels")
    if a.samples is None:
        a.samples = 48 if a.shading == "lit" else 32
    if a.mesh != "suzanne" and not os.path.isfile(a.mesh):
        fail(f"{a.mesh}: no such mesh file (an .obj, .ply, .gltf or .glb, or `suzanne`)")
    return a


def subdivide(obj, levels):
    if levels > 0:
        mod = obj.modifiers.new("subdivision", "SUBSURF")
        mod.levels = mod.render_levels = levels
        bpy.ops.object.modifier_apply(modifier=mod.name)


def import_mesh(path):
    """The mesh as one object (parts joined), its transforms applied."""
    bpy.ops.wm.read_factory_settings(use_empty=True)
    if path == "suzanne":
        bpy.ops.mesh.primitive_monkey_add(size=2.0)
        return bpy.context.active_object
    ext = os.path.splitext(path)[1].lower()
    if ext == ".obj":
        bpy.ops.wm.obj_import(filepath=path)
    elif ext == ".ply":
        bpy.ops.wm.ply_import(filepath=path)
    elif ext in (".gltf", ".glb"):
        bpy.ops.import_scene.gltf(filepath=path)
    else:
        sys.exit(f"{path}: unknown mesh format `{ext}`; give an .obj, .ply, .gltf or .glb file")
    meshes = [o for o in bpy.context.scene.objects if o.type == "MESH"]
    if not meshes:
        sys.exit(f"{path}: the file holds no mesh")
    for o in bpy.context.scene.objects:
        o.select_set(o in meshes)
    bpy.context.view_layer.objects.active = meshes[0]
    if len(meshes) > 1:
        bpy.ops.object.join()
    obj = bpy.context.active_object
    # Parents (glTF nodes) and the object's own transform go into the vertices.
    bpy.ops.object.parent_clear(type="CLEAR_KEEP_TRANSFORM")
    bpy.ops.object.transform_apply(location=True, rotation=True, scale=True)
    for o in list(bpy.context.scene.objects):
        if o is not obj:
            bpy.data.objects.remove(o)
    if len(obj.data.vertices) == 0 or len(obj.data.polygons) == 0:
        sys.exit(f"{path}: the mesh has no faces")
    return obj


def normalise(obj, size, up_axis):
    """Turns the long axis to z, centres the bounding box on the origin, scales its longest side
    to `size`; applied to the vertices, so the object's matrix is the identity."""
    turn = {"x": Matrix.Rotation(-math.pi / 2, 4, "Y"), "y": Matrix.Rotation(math.pi / 2, 4, "X")}
    obj.data.transform(turn.get(up_axis, Matrix.Identity(4)))
    vs = [v.co for v in obj.data.vertices]
    lo = Vector([min(v[i] for v in vs) for i in range(3)])
    hi = Vector([max(v[i] for v in vs) for i in range(3)])
    extent = max(hi - lo)
    if extent <= 0:
        sys.exit("the mesh is a single point")
    s = size / extent
    obj.data.transform(Matrix.Diagonal((s, s, s, 1.0)) @ Matrix.Translation(-(lo + hi) / 2))
    obj.data.update()
    obj.matrix_world = Matrix.Identity(4)


def socket(sockets, name, kind="RGBA"):
    """A Mix node has a float, a vector and a colour socket of each name: the one of `kind`."""
    return next(x for x in sockets if x.name == name and x.type == kind)


def material(obj, shading, edge, seed):
    """A Voronoi pattern of colours on the undeformed (generated) coordinates, dark borders."""
    mat = bpy.data.materials.new("surface")
    mat.use_nodes = True
    nodes, links = mat.node_tree.nodes, mat.node_tree.links
    nodes.clear()
    coords = nodes.new("ShaderNodeTexCoord")
    mapping = nodes.new("ShaderNodeMapping")
    # The seed moves the pattern: other cells, other colours.
    rng = random.Random(seed)
    mapping.inputs["Location"].default_value = [rng.uniform(0, 100) for _ in range(3)]
    links.new(coords.outputs["Generated"], mapping.inputs["Vector"])
    cells = nodes.new("ShaderNodeTexVoronoi")
    cells.inputs["Scale"].default_value = 6.0
    links.new(mapping.outputs["Vector"], cells.inputs["Vector"])
    borders = nodes.new("ShaderNodeTexVoronoi")
    borders.feature = "DISTANCE_TO_EDGE"
    borders.inputs["Scale"].default_value = 6.0
    links.new(mapping.outputs["Vector"], borders.inputs["Vector"])
    # Pastel cell colours: 0.35 + 0.65 * the cell's random colour.
    pastel = nodes.new("ShaderNodeMix")
    pastel.data_type = "RGBA"
    socket(pastel.inputs, "Factor", "VALUE").default_value = 0.65
    socket(pastel.inputs, "A").default_value = (0.35, 0.35, 0.35, 1.0)
    links.new(cells.outputs["Color"], socket(pastel.inputs, "B"))
    # Borders (distance to the cell edge below `edge`, in texture units) at 30% brightness.
    border = nodes.new("ShaderNodeMath")
    border.operation = "LESS_THAN"
    border.inputs[1].default_value = edge * 6.0
    links.new(borders.outputs["Distance"], border.inputs[0])
    dark = nodes.new("ShaderNodeMix")
    dark.data_type = "RGBA"
    dark.blend_type = "MULTIPLY"
    socket(dark.inputs, "B").default_value = (0.3, 0.3, 0.3, 1.0)
    links.new(border.outputs["Value"], socket(dark.inputs, "Factor", "VALUE"))
    links.new(socket(pastel.outputs, "Result"), socket(dark.inputs, "A"))
    colour = socket(dark.outputs, "Result")
    out = nodes.new("ShaderNodeOutputMaterial")
    if shading == "emission":
        shader = nodes.new("ShaderNodeEmission")
        shader.inputs["Strength"].default_value = 1.0
        links.new(colour, shader.inputs["Color"])
        links.new(shader.outputs["Emission"], out.inputs["Surface"])
    else:
        shader = nodes.new("ShaderNodeBsdfPrincipled")
        shader.inputs["Roughness"].default_value = 0.35
        links.new(colour, shader.inputs["Base Color"])
        links.new(shader.outputs["BSDF"], out.inputs["Surface"])
    obj.data.materials.clear()
    obj.data.materials.append(mat)
    for poly in obj.data.polygons:
        poly.use_smooth = True


def world_and_lights(shading):
    world = bpy.data.worlds.new("world")
    bpy.context.scene.world = world
    world.use_nodes = True
    background = world.node_tree.nodes["Background"]
    if shading == "emission":
        # No light: emission alone shows.
        background.inputs["Strength"].default_value = 0.0
        return
    background.inputs["Color"].default_value = (0.5, 0.5, 0.5, 1.0)
    background.inputs["Strength"].default_value = 0.6
    sun = bpy.data.objects.new("sun", bpy.data.lights.new("sun", "SUN"))
    sun.data.energy = 3.0
    sun.rotation_euler = (math.radians(40), math.radians(20), math.radians(30))
    bpy.context.scene.collection.objects.link(sun)


def add_lattice(obj, nodes_xyz, interp, margin):
    """A lattice boxing the mesh with `margin`; its rest nodes in world coordinates."""
    data = bpy.data.lattices.new("lattice")
    data.points_u, data.points_v, data.points_w = nodes_xyz
    data.interpolation_type_u = data.interpolation_type_v = data.interpolation_type_w = interp
    data.use_outside = False
    lat = bpy.data.objects.new("lattice", data)
    bpy.context.scene.collection.objects.link(lat)
    vs = [v.co for v in obj.data.vertices]
    lo = Vector([min(v[i] for v in vs) - margin for i in range(3)])
    hi = Vector([max(v[i] for v in vs) + margin for i in range(3)])
    # The lattice object's frame maps the box of its points (in the lattice's local coordinates)
    # onto the mesh's box with the margin.
    local = [p.co for p in data.points]
    llo = Vector([min(c[i] for c in local) for i in range(3)])
    lhi = Vector([max(c[i] for c in local) for i in range(3)])
    scale = [(hi[i] - lo[i]) / (lhi[i] - llo[i]) for i in range(3)]
    lat.matrix_world = (
        Matrix.Translation((lo + hi) / 2)
        @ Matrix.Diagonal((*scale, 1.0))
        @ Matrix.Translation(-(llo + lhi) / 2)
    )
    mod = obj.modifiers.new("lattice", "LATTICE")
    mod.object = lat
    mod.strength = 1.0
    bpy.context.view_layer.update()
    return lat


def deform_world(op, p, z_lo, z_hi, bend_deg, twist_deg):
    """The operator's map of one lattice node in world coordinates."""
    length = z_hi - z_lo
    if op == "bend":
        theta = math.radians(bend_deg)
        r = length / theta
        z_mid = 0.5 * (z_lo + z_hi)
        phi = (p.z - z_mid) / r
        return Vector((p.x, r - (r - p.y) * math.cos(phi), z_mid + (r - p.y) * math.sin(phi)))
    if op == "twist":
        a = math.radians(twist_deg) * (p.z - z_lo) / length
        c, s = math.cos(a), math.sin(a)
        return Vector((c * p.x - s * p.y, s * p.x + c * p.y, p.z))
    return p.copy()


def op_params(op, z_lo, z_hi, args):
    if op == "bend":
        return {
            "angle_deg": args.bend_deg,
            "towards": "+y",
            "axis": "x",
            "kind": "symmetric C-bend of the lattice z range, arc centre at (y=L/theta, z=z_mid) "
            "in world, L=zmax-zmin, neutral axis y=0 keeps its length",
            "z_range_world": [z_lo, z_hi],
        }
    if op == "twist":
        return {
            "angle_deg": args.twist_deg,
            "axis": "z through x=y=0",
            "kind": "rotation angle = angle_deg*(z-zmin)/(zmax-zmin), bottom fixed",
            "z_range_world": [z_lo, z_hi],
        }
    return {"kind": "identity"}


def set_lattice(lat, op, args):
    """Moves the lattice's nodes for `op`; returns the lattice JSON (world coordinates)."""
    mw = lat.matrix_world
    points = lat.data.points
    rest_world = [mw @ p.co for p in points]
    z_lo, z_hi = min(p.z for p in rest_world), max(p.z for p in rest_world)
    inverse = mw.inverted()
    for p, w in zip(points, rest_world):
        if op == "rest":
            # Exactly the rest nodes: no round trip through the lattice's matrix.
            p.co_deform = p.co.copy()
        else:
            p.co_deform = inverse @ deform_world(op, w, z_lo, z_hi, args.bend_deg, args.twist_deg)
    bpy.context.view_layer.update()
    return {
        "op": op,
        "params": op_params(op, z_lo, z_hi, args),
        "points_uvw": list(args.lattice),
        "point_order": "index = u + nu*(v + nv*w); u along x, v along y, w along z",
        "interpolation_uvw": [args.interp] * 3,
        "lattice_matrix_world": [list(r) for r in mw],
        "object_matrix_world": [list(r) for r in Matrix.Identity(4)],
        "modifier_strength": 1.0,
        "rest_points_local": [list(p.co) for p in points],
        "deformed_points_local": [list(p.co_deform) for p in points],
        "rest_points_world": [list(w) for w in rest_world],
        "deformed_points_world": [list(mw @ p.co_deform) for p in points],
        "coordinates": "world = frame of transform_matrix in transforms_*.json; "
        "mesh_rest.ply is world",
        "blender": bpy.app.version_string,
    }


def write_mesh_ply(path, obj):
    """The evaluated (deformed) mesh in world coordinates as binary PLY: vertices with a colour
    from their undeformed position, and faces, vertex for vertex with the mesh."""
    deps = bpy.context.evaluated_depsgraph_get()
    ev = obj.evaluated_get(deps)
    mesh = ev.to_mesh()
    verts = [ev.matrix_world @ v.co for v in mesh.vertices]
    rest = [v.co for v in obj.data.vertices]
    assert len(verts) == len(rest), "the lattice modifier keeps the vertex count"
    faces = [list(p.vertices) for p in mesh.polygons]
    header = (
        "ply\nformat binary_little_endian 1.0\ncomment Blender lattice dataset mesh, world coords\n"
        f"element vertex {len(verts)}\nproperty float x\nproperty float y\nproperty float z\n"
        "property uchar red\nproperty uchar green\nproperty uchar blue\n"
        f"element face {len(faces)}\nproperty list uchar int vertex_indices\nend_header\n"
    )
    with open(path, "wb") as f:
        f.write(header.encode("ascii"))
        for v, r in zip(verts, rest):
            rgb = [max(0, min(255, int(128 + 120 * c))) for c in r]
            f.write(struct.pack("<3f3B", v.x, v.y, v.z, *rgb))
        for face in faces:
            f.write(struct.pack(f"<B{len(face)}i", len(face), *face))
    ev.to_mesh_clear()


def sphere_points_fibonacci(n):
    golden = math.pi * (3.0 - math.sqrt(5.0))
    for i in range(n):
        z = 1.0 - 2.0 * (i + 0.5) / n
        r = math.sqrt(max(0.0, 1.0 - z * z))
        yield Vector((r * math.cos(golden * i), r * math.sin(golden * i), z))


def sphere_points_random(n, seed):
    rng = random.Random(seed)
    for _ in range(n):
        z = rng.uniform(-1.0, 1.0)
        a = rng.uniform(0.0, 2.0 * math.pi)
        r = math.sqrt(1.0 - z * z)
        yield Vector((r * math.cos(a), r * math.sin(a), z))


def look_at(eye):
    """Camera-to-world of a Blender camera at `eye` looking at the origin, +z up in the image
    (x up near the poles)."""
    forward = -eye.normalized()
    up = Vector((0, 0, 1)) if abs(forward.z) < 0.999 else Vector((1, 0, 0))
    right = forward.cross(up).normalized()
    true_up = right.cross(forward)
    m = Matrix.Identity(4)
    for i in range(3):
        # Blender cameras look along their local -Z with +Y up.
        m[i][0], m[i][1], m[i][2], m[i][3] = right[i], true_up[i], -forward[i], eye[i]
    return m


def render_split(out, split, directions, radius, camera, args):
    if args.no_render:
        return
    scene = bpy.context.scene
    os.makedirs(os.path.join(out, split), exist_ok=True)
    frames = []
    for i, d in enumerate(directions):
        m = look_at(d * radius)
        camera.matrix_world = m
        name = f"./{split}/r_{i}"
        scene.render.filepath = os.path.join(out, split, f"r_{i}.png")
        bpy.ops.render.render(write_still=True)
        frames.append({"file_path": name, "transform_matrix": [list(r) for r in m]})
    focal = 0.5 * args.res / math.tan(0.5 * camera.data.angle_x)
    with open(os.path.join(out, f"transforms_{split}.json"), "w") as f:
        json.dump(
            {
                "camera_angle_x": camera.data.angle_x,
                "w": args.res,
                "h": args.res,
                "fl_x": focal,
                "fl_y": focal,
                "cx": args.res / 2,
                "cy": args.res / 2,
                "frames": frames,
            },
            f,
            indent=1,
        )


def main(argv):
    args = parse_args(argv)
    started = time.time()
    obj = import_mesh(args.mesh)
    subdivide(obj, args.subdivide)
    normalise(obj, args.size, args.up_axis)
    material(obj, args.shading, args.edge, args.seed)
    world_and_lights(args.shading)
    lat = add_lattice(obj, args.lattice, args.interp, args.margin)

    scene = bpy.context.scene
    scene.render.engine = "CYCLES"
    scene.cycles.device = "CPU"
    scene.cycles.samples = args.samples
    scene.cycles.use_denoising = False
    scene.render.resolution_x = scene.render.resolution_y = args.res
    scene.render.resolution_percentage = 100
    scene.render.film_transparent = True
    scene.render.image_settings.file_format = "PNG"
    scene.render.image_settings.color_mode = "RGBA"
    scene.render.image_settings.color_depth = "8"
    scene.view_settings.view_transform = "Standard"
    scene.render.threads_mode = "FIXED" if args.threads > 0 else "AUTO"
    if args.threads > 0:
        scene.render.threads = args.threads
    camera = bpy.data.objects.new("camera", bpy.data.cameras.new("camera"))
    camera.data.lens, camera.data.sensor_width, camera.data.sensor_fit = 50.0, 36.0, "HORIZONTAL"
    camera.data.clip_start, camera.data.clip_end = 0.01, 100.0
    scene.collection.objects.link(camera)
    scene.camera = camera
    # Far enough that the mesh in each of its states fits every view, with a 5% border.
    reach = 0.0
    for op in ["rest", *args.ops]:
        set_lattice(lat, op, args)
        deps = bpy.context.evaluated_depsgraph_get()
        ev = obj.evaluated_get(deps)
        reach = max(reach, max((ev.matrix_world @ v.co).length for v in ev.data.vertices))
    radius = 1.05 * reach / math.sin(0.5 * camera.data.angle_x)

    os.makedirs(args.out, exist_ok=True)
    seconds = {}
    t = time.time()
    set_lattice(lat, "rest", args)
    render_split(args.out, "train", list(sphere_points_fibonacci(args.n_train)), radius, camera, args)
    seconds["train"] = time.time() - t
    test_dirs = list(sphere_points_random(args.n_test, 1000))
    for op in args.ops:
        t = time.time()
        lattice = set_lattice(lat, op, args)
        with open(os.path.join(args.out, f"lattice_{op}.json"), "w") as f:
            json.dump(lattice, f)
        write_mesh_ply(os.path.join(args.out, f"mesh_{op}.ply"), obj)
        render_split(args.out, f"test_{op}", test_dirs, radius, camera, args)
        seconds[f"test_{op}"] = time.time() - t
    if "rest" not in args.ops:
        set_lattice(lat, "rest", args)
        write_mesh_ply(os.path.join(args.out, "mesh_rest.ply"), obj)

    name = args.name or (
        "suzanne" if args.mesh == "suzanne" else os.path.splitext(os.path.basename(args.mesh))[0]
    )
    meta = {
        "object": name,
        "args": {k: v for k, v in vars(args).items()},
        "n_vertices": len(obj.data.vertices),
        "n_faces": len(obj.data.polygons),
        "camera_radius": radius,
        "camera_angle_x": camera.data.angle_x,
        "train_cameras": "Fibonacci full sphere",
        "test_cameras": "uniform random full sphere, seed 1000, shared by all test_<op>",
        "shading": args.shading,
        "blender": bpy.app.version_string,
        "render_seconds": seconds,
        "total_seconds": time.time() - started,
        "made_by": "tools/lattice_dataset.py",
    }
    with open(os.path.join(args.out, "meta.json"), "w") as f:
        json.dump(meta, f, indent=1)
    print(f"lattice_dataset: wrote {args.out} in {time.time() - started:.0f} s")


if __name__ == "__main__":
    main(sys.argv[1:])
