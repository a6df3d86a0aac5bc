"""Issue 29's lighting settings: per-light modes and layers, per-node lightmap / static /
cast_shadows / scale, read from glTF extras (nested and flat, as Blender's exporter writes them)
and from --settings [[objects]] tables (io.gltf_settings, core.lighting_settings)."""

import json
import math
from pathlib import Path

import numpy as np
import pygltflib as gl
import pytest

from lightbake.core.errors import InputError, SettingsError
from lightbake.core.lighting_settings import BAKED, INDIRECT, LIGHT_MODES, REALTIME, SHADOWMASK
from lightbake.io import gltfdoc
from lightbake.io.gltf_lights import read_lights
from lightbake.io.gltf_nodes import walk_nodes
from lightbake.io.gltf_settings import object_rules, read_lighting_settings, read_object_rules
from lightbake.io.load import load

FIXTURE = Path(__file__).resolve().parents[1] / "fixtures" / "blender" / "modes.glb"


def _doc(lights=(), nodes=(), materials=()):
    """A document of nodes [(name, extras, light index or None, parent index or None)], lights
    [(type, extras)] and materials [(name, extras, emissive)]; no meshes (the reader needs none)."""
    doc = gltfdoc.new_document()
    for name, extras, light, parent in nodes:
        i = gltfdoc.add_node(doc, name, root=parent is None,
                             extensions=None if light is None else {"KHR_lights_punctual": {"light": light}})
        doc.nodes[i].extras = extras
        if parent is not None:
            doc.nodes[parent].children = (doc.nodes[parent].children or []) + [i]
    if lights:
        doc.extensions = {"KHR_lights_punctual": {"lights": [
            {"type": kind, "name": f"L{k}", "intensity": 10.0, "extras": extras,
             **({"spot": {"outerConeAngle": 0.5}} if kind == "spot" else {})} for k, (kind, extras) in enumerate(lights)]}}
        doc.extensionsUsed = ["KHR_lights_punctual"]
    for name, extras, emissive in materials:
        m = gltfdoc.add_material(doc, name, emissive=(1, 1, 1) if emissive else (0, 0, 0))
        doc.materials[m].extras = extras
    return doc


def _read(doc, path="scene.glb", **kw):
    return read_lighting_settings(doc, Path(path), **kw)


# --- the Blender fixture ---------------------------------------------------------------------


def test_blender_exporter_writes_the_extras_where_the_reader_reads_them():
    """modes.py set each property on a Blender data block or object; the exporter must have put a
    light data block's under the KHR_lights_punctual light, a light object's on its node, an
    object's on its node, a material's on the material, and each bool as the integer 0."""
    doc = gl.GLTF2().load(str(FIXTURE))
    assert doc.asset.generator.startswith("Khronos glTF Blender I/O v3.4")
    node = {n.name: n for n in doc.nodes}
    lights = {d["name"]: d for d in doc.extensions["KHR_lights_punctual"]["lights"]}
    assert lights["Ceiling lamp"]["extras"] == {"lightbake": {"mode": "shadowmask", "layer": "night"}}
    assert "extras" not in lights["Desk lamp"]
    assert node["Desk lamp"].extras == {"lightbake_mode": "indirect", "lightbake_layer": "night"}
    assert lights["Window sun"]["extras"] == {"lightbake_mode": "baked", "lightbake_layer": "day"}
    assert node["Window sun"].extras == {"lightbake": {"mode": "realtime"}}
    for name, extras in (("Chair", {"lightbake": {"lightmap": 0}}), ("Character", {"lightbake_static": 0}),
                         ("Curtain", {"lightbake": {"cast_shadows": 0}}), ("Floor", {"lightbake_scale": 2.0})):
        assert node[name].extras == extras, name
        assert type(next(iter(extras.values())) if name in ("Character", "Floor") else
                    next(iter(extras["lightbake"].values()))) is (float if name == "Floor" else int)
    assert node["Chair back"].extras in ({}, None)
    assert doc.nodes.index(node["Chair back"]) in node["Chair"].children
    assert {m.name: m.extras for m in doc.materials}["Bulb glow"] == {"lightbake_layer": "night"}


def test_reader_returns_the_settings_modes_py_intended_for_every_light_and_object():
    intended = json.loads(FIXTURE.with_suffix(".json").read_text())
    doc = gl.GLTF2().load(str(FIXTURE))
    settings, warnings = _read(doc, FIXTURE)
    assert warnings == []
    scene = load(FIXTURE)
    assert settings.lights.names == scene.lights.names  # the same lights in the same order as the load's
    got = dict(zip(settings.lights.names, zip(settings.lights.mode_names(), settings.light_layer_names())))
    assert got == {name: (v["mode"], v["layer"]) for name, v in intended["lights"].items()}
    assert dict(zip(settings.lights.names, settings.lights.mode_from)) == {
        "Ceiling lamp": "light", "Desk lamp": "node", "Window sun": "light"}
    nodes = settings.nodes
    for i, n in enumerate(doc.nodes):
        want = {"lightmap": True, "static": True, "cast_shadows": True, "scale": 1.0,
                **intended["objects"].get(n.name, {})}
        have = {"lightmap": bool(nodes.lightmap[i]), "static": bool(nodes.static[i]),
                "cast_shadows": bool(nodes.cast_shadows[i]), "scale": float(nodes.scale[i])}
        assert have == want, n.name
    changed = {doc.nodes[i].name for i in np.flatnonzero(nodes.changed())}
    assert changed == set(intended["objects"])
    per_instance = nodes.for_instances(scene.instances.node)
    for k, i in enumerate(scene.instances.node):
        assert per_instance.lightmap[k] == nodes.lightmap[i] and per_instance.scale[k] == nodes.scale[i]
    material = {m.name: settings.layers[settings.material_layer[k]] for k, m in enumerate(doc.materials)}
    assert material == {"Grey": "default", "Bulb glow": "night"}
    assert settings.layers == ("default", "night", "day")


def test_settings_rules_on_the_blender_fixture(tmp_path):
    """A --settings file over modes.glb: "Desk*" matches the desk and the desk lamp's node; the
    rule's mode reaches the lamp (beating its node's extras), its scale both nodes."""
    toml = tmp_path / "room.toml"
    toml.write_text('[[objects]]\nmatch = "Desk*"\nmode = "realtime"\nscale = 0.5\n'
                    '[[objects]]\nmatch = "Chair"\nlightmap = true\n')
    doc = gl.GLTF2().load(str(FIXTURE))
    s, warnings = _read(doc, FIXTURE, rules=read_object_rules(toml))
    assert warnings == []
    assert dict(zip(s.lights.names, s.lights.mode_names())) == {
        "Ceiling lamp": "shadowmask", "Desk lamp": "realtime", "Window sun": "baked"}
    scale = {n.name: float(s.nodes.scale[i]) for i, n in enumerate(doc.nodes)}
    lightmap = {n.name: bool(s.nodes.lightmap[i]) for i, n in enumerate(doc.nodes)}
    assert scale["Desk"] == scale["Desk lamp"] == 0.5 and scale["Floor"] == 2.0
    assert lightmap["Chair"] and lightmap["Chair back"]  # the rule overrides the extras; the child inherits it


# --- extras: precedence and inheritance --------------------------------------------------------


def test_light_extras_win_over_node_extras_and_nested_equals_flat():
    doc = _doc(lights=[("point", {"lightbake": {"mode": "indirect"}}), ("spot", {"lightbake_layer": "day"}),
                       ("directional", {})],
               nodes=[("A", {"lightbake_mode": "realtime", "lightbake_layer": "x"}, 0, None),
                      ("B", {"lightbake": {"mode": "shadowmask"}}, 1, None), ("C", {}, 2, None)])
    s, _ = _read(doc)
    assert list(s.lights.mode) == [INDIRECT, SHADOWMASK, BAKED]
    assert s.light_layer_names() == ["x", "day", "default"]  # A's light says no layer: its node's
    assert s.lights.mode_from == ["light", "node", "default"]
    s, _ = _read(doc, default_mode="realtime")
    assert list(s.lights.mode) == [INDIRECT, SHADOWMASK, REALTIME]


def test_node_settings_are_inherited_unless_the_child_says_otherwise():
    doc = _doc(nodes=[("Root", {"lightbake": {"lightmap": 0, "scale": 3}}, None, None),
                      ("Kid", {}, None, 0), ("Grandkid", {}, None, 1),
                      ("Rebel", {"lightbake_lightmap": True, "lightbake_cast_shadows": 0}, None, 0),
                      ("Other", {"unrelated": 5, "lightbakery": 1}, None, None)])
    s, _ = _read(doc)
    assert list(s.nodes.lightmap) == [False, False, False, True, True]
    assert list(s.nodes.scale) == [3.0, 3.0, 3.0, 3.0, 1.0]
    assert list(s.nodes.cast_shadows) == [True, True, True, False, True]
    assert list(s.nodes.given) == [True, False, False, True, False]
    assert list(s.nodes.changed()) == [True, True, True, True, False]


def test_settings_rules_win_over_extras_the_later_rule_wins_and_children_inherit(tmp_path):
    toml = tmp_path / "s.toml"
    toml.write_text('quality = "high"\n'
                    '[[objects]]\nmatch = "Chair*"\nlightmap = false\nscale = 0.5\n'
                    '[[objects]]\nmatch = "Chair 2"\nscale = 4.0\n'
                    '[[objects]]\nmatch = "Lamp*"\nmode = "shadowmask"\nlayer = "night"\n'
                    '[[objects]]\nmatch = "Sofa*"\ncast-shadows = false\n')
    rules = read_object_rules(toml)
    assert [r.match for r in rules] == ["Chair*", "Chair 2", "Lamp*", "Sofa*"]
    assert rules[3].values == {"cast_shadows": False}
    doc = _doc(lights=[("point", {"lightbake_mode": "indirect"})],
               nodes=[("Chair 1", {"lightbake_lightmap": 1}, None, None), ("Chair 2", {}, None, None),
                      ("Leg", {}, None, 1), ("Lamp", {}, 0, None), ("chair 3", {}, None, None)])
    s, warnings = _read(doc, rules=rules)
    assert list(s.nodes.lightmap) == [False, False, False, True, True]  # the rule beats Chair 1's extras
    assert list(s.nodes.scale) == [0.5, 4.0, 4.0, 1.0, 1.0]  # globs are case-sensitive: not 'chair 3'
    assert s.lights.mode_names() == ["shadowmask"] and s.lights.mode_from == ["settings"]
    assert s.light_layer_names() == ["night"]
    assert warnings == [f"settings: {toml}: [[objects]] 4 match 'Sofa*' matches no node of scene.glb"]


def test_rule_with_light_keys_matching_no_light_warns():
    rules = object_rules({"objects": [{"match": "Chair", "mode": "indirect"}]}, "s.toml")
    _, warnings = _read(_doc(nodes=[("Chair", {}, None, None)]), rules=rules)
    assert len(warnings) == 1 and "'Chair' gives mode but matches no light's node" in warnings[0]


def test_material_layer_and_a_warning_for_a_layer_on_a_material_that_emits_nothing():
    doc = _doc(materials=[("Neon", {"lightbake": {"layer": "night"}}, True), ("Wood", {"lightbake_layer": "day"}, False),
                          ("Plain", {}, False)])
    s, warnings = _read(doc)
    assert [s.layers[k] for k in s.material_layer] == ["night", "day", "default"]
    assert len(warnings) == 1 and "/materials/1 'Wood'" in warnings[0] and "emits no light" in warnings[0]


def test_extras_survive_a_glb_round_trip(tmp_path):
    doc = _doc(lights=[("spot", {"lightbake": {"mode": "realtime", "layer": "day"}})],
               nodes=[("Lamp", {"lightbake_static": 0}, 0, None)])
    path = tmp_path / "lamp.glb"
    path.write_bytes(gltfdoc.glb_bytes(doc))
    back = gl.GLTF2().load(str(path))
    s, _ = _read(back, path)
    assert s.lights.mode_names() == ["realtime"] and s.light_layer_names() == ["day"] and not s.nodes.static[0]


def test_light_order_matches_read_lights_with_hidden_and_nested_lights():
    doc = _doc(lights=[("point", {"lightbake_mode": "indirect"}), ("point", {}), ("directional", {})],
               nodes=[("Parent", {}, None, None), ("Second", {}, 1, 0), ("First", {}, 2, None), ("Hidden", {}, 0, None)])
    doc.nodes[3].extensions["KHR_node_visibility"] = {"visible": False}
    nodes = list(walk_nodes(doc, Path("x.glb")))
    s, _ = _read(doc, nodes=nodes)
    assert s.lights.names == read_lights(doc, nodes, Path("x.glb")).names == ["L1", "L2"]
    assert list(s.lights.light) == [1, 2] and list(s.lights.node) == [1, 2]


# --- bad input -------------------------------------------------------------------------------


@pytest.mark.parametrize("where, extras, key, says", [
    ("light", {"lightbake": {"mode": "bakd"}}, "extras.lightbake.mode", "not a light mode"),
    ("light", {"lightbake_layer": 3}, "extras.lightbake_layer", "not a string"),
    ("light", {"lightbake_layer": ""}, "extras.lightbake_layer", "layer's name"),
    ("light", {"lightbake_layer": "../x"}, "extras.lightbake_layer", "layer's name"),
    ("light", {"lightbake": {"lightmap": False}}, "extras.lightbake.lightmap", "not a setting of a light"),
    ("light node", {"lightbake_mode": 1}, "extras.lightbake_mode", "not a light mode"),
    ("node", {"lightbake": {"scale": 0}}, "extras.lightbake.scale", "not a finite number > 0"),
    ("node", {"lightbake_scale": -2.0}, "extras.lightbake_scale", "not a finite number > 0"),
    ("node", {"lightbake_scale": math.nan}, "extras.lightbake_scale", "not a finite number > 0"),
    ("node", {"lightbake_scale": math.inf}, "extras.lightbake_scale", "not a finite number > 0"),
    ("node", {"lightbake_scale": True}, "extras.lightbake_scale", "not a finite number > 0"),
    ("node", {"lightbake": {"lightmap": 2}}, "extras.lightbake.lightmap", "not true or false"),
    ("node", {"lightbake_static": "false"}, "extras.lightbake_static", "not true or false"),
    ("node", {"lightbake_cast_shadows": 1.0}, "extras.lightbake_cast_shadows", "not true or false"),
    ("node", {"lightbake": {"lightmapp": False}}, "extras.lightbake.lightmapp", "not a setting of a node"),
    ("node", {"lightbake_mode": "baked"}, "extras.lightbake_mode", "this node places no light"),
    ("node", {"lightbake": {"scale": 2.0}, "lightbake_scale": 3.0}, "extras.lightbake_scale", "give one"),
    ("node", {"lightbake": True}, "extras.lightbake", "not an object of settings"),
    ("material", {"lightbake": {"mode": "baked"}}, "extras.lightbake.mode", "not a setting of a material"),
    ("material", {"lightbake_layer": ["day"]}, "extras.lightbake_layer", "not a string"),
    ("light", {"lightbake_range": 0}, "extras.lightbake_range", "not a finite number > 0 (the light's range"),
    ("light", {"lightbake": {"range": "far"}}, "extras.lightbake.range", "not a finite number > 0"),
    ("light node", {"lightbake_range": -3.0}, "extras.lightbake_range", "not a finite number > 0"),
    ("node", {"lightbake_range": 5.0}, "extras.lightbake_range", "this node places no light"),
])
def test_bad_extras_are_one_line_errors_naming_file_object_and_key(where, extras, key, says):
    nodes = [("Ground", {}, None, None), ("Bench", extras if where == "node" else {}, None, None),
             ("Lamp", extras if where == "light node" else {}, 0, None)]
    doc = _doc(lights=[("spot", {}), ("point", extras if where == "light" else {})], nodes=nodes + [("Bulb", {}, 1, None)],
               materials=[("Plain", {}, False), ("Neon", extras if where == "material" else {}, True)])
    with pytest.raises(InputError) as e:
        _read(doc, "room.glb")
    message = str(e.value)
    assert "\n" not in message and message.startswith("load: room.glb: ")
    place = {"light": "/extensions/KHR_lights_punctual/lights/1 'L1'", "light node": "/nodes/2 'Lamp'",
             "node": "/nodes/1 'Bench'", "material": "/materials/1 'Neon'"}[where]
    assert place in message and key in message and says in message, message


@pytest.mark.parametrize("table, says", [
    ({"match": "A", "mode": "sometimes"}, "mode is 'sometimes', not a light mode"),
    ({"match": "A", "scale": 0}, "scale is 0, not a finite number > 0"),
    ({"match": "A", "scale": -1.5}, "scale is -1.5"),
    ({"match": "A", "scale": math.nan}, "scale is nan"),
    ({"match": "A", "lightmap": 0}, "lightmap is 0, not true or false"),  # TOML has booleans: no 0/1 there
    ({"match": "A", "layer": 7}, "layer is 7, not a string"),
    ({"match": "A", "colour": "red"}, "unknown key 'colour'"),
    ({"lightmap": False}, "match is None"),
    ({"match": "", "lightmap": False}, "match is ''"),
])
def test_bad_objects_tables_are_one_line_settings_errors(table, says):
    with pytest.raises(SettingsError) as e:
        object_rules({"objects": [{"match": "Fine", "static": False}, table]}, "bake.toml")
    message = str(e.value)
    assert "\n" not in message and message.startswith("settings: bake.toml: [[objects]] 2") and says in message, message


def test_objects_that_are_not_tables_and_unreadable_files(tmp_path):
    with pytest.raises(SettingsError, match="must be \\[\\[objects\\]\\] tables"):
        object_rules({"objects": {"match": "A"}}, "s.toml")
    assert object_rules({"quality": "high"}, "s.toml") == []
    bad = tmp_path / "bad.toml"
    bad.write_text("[[objects]\n")
    with pytest.raises(SettingsError, match="not valid TOML"):
        read_object_rules(bad)
    with pytest.raises(SettingsError, match="no such file"):
        read_object_rules(tmp_path / "none.toml")
    with pytest.raises(SettingsError, match="light mode must be one of"):
        _read(_doc(), default_mode="dynamic")


def test_modes_are_the_documented_four():
    assert LIGHT_MODES == ("baked", "indirect", "shadowmask", "realtime")
    assert (BAKED, INDIRECT, SHADOWMASK, REALTIME) == (0, 1, 2, 3)


def test_a_baked_output_reads_back_with_the_same_settings(tmp_path):
    """lightbake's export writes keys of its own into materials' extras.lightbake (an EXR
    lightmap's name, texCoord, encoding); reading the output again must skip them (OUTPUT_KEYS)
    and find the input's settings unchanged (the export keeps the source's extras)."""
    from lightbake.core.settings import Settings
    from lightbake.run.bake import bake
    out = tmp_path / "modes.glb"
    bake(FIXTURE, out, Settings(quality="draft", resolution=32, lightmap_format="exr", denoise=False, threads=1))
    baked = gl.GLTF2().load(str(out))
    assert any("encoding" in ((m.extras or {}).get("lightbake") or {}) for m in baked.materials)
    before, _ = _read(gl.GLTF2().load(str(FIXTURE)), FIXTURE)
    after, warnings = _read(baked, out)
    assert warnings == []
    assert after.lights.names == before.lights.names and np.array_equal(after.lights.mode, before.lights.mode)
    assert after.light_layer_names() == before.light_layer_names()
    by_name = {n.name: i for i, n in enumerate(baked.nodes)}
    for i, n in enumerate(gl.GLTF2().load(str(FIXTURE)).nodes):
        j = by_name[n.name]
        assert (after.nodes.lightmap[j], after.nodes.static[j], after.nodes.cast_shadows[j], after.nodes.scale[j]) == \
            (before.nodes.lightmap[i], before.nodes.static[i], before.nodes.cast_shadows[i], before.nodes.scale[i]), n.name


def test_output_keys_are_skipped_only_where_lightbake_writes_them():
    doc = _doc(materials=[("Lit", {"lightbake": {"lightmap": "x_lightmap0.exr", "texCoord": 1, "layer": "day"}}, True)])
    s, _ = _read(doc)
    assert s.layers[s.material_layer[0]] == "day"
    with pytest.raises(InputError, match="extras.lightbake_lightmap: not a setting of a material"):
        _read(_doc(materials=[("Flat", {"lightbake_lightmap": False}, True)]))  # flat keys are never lightbake's
    with pytest.raises(InputError, match="extras.lightbake.texCoord: not a setting of a node"):
        _read(_doc(nodes=[("N", {"lightbake": {"texCoord": 1}}, None, None)]))


def test_a_light_range_setting_is_the_lights_glTF_range_in_the_bake_and_the_output(tmp_path):
    """`range` (Blender: the light's custom property lightbake_range; its exporter writes no glTF
    range): load puts it in place of the light's glTF range (the light's own extras first, then its
    node's, then a rule; none: the file's range stands); the bake windows the light by it (a texel
    beyond it gets none of that light); an engine-drawn light gets it as its KHR_lights_punctual
    range in the output, so the engine bounds it alike."""
    from lightbake.core.settings import Settings
    from lightbake.fixtures import analytic
    from lightbake.run.bake import bake
    src = analytic.plane_with_point_light(tmp_path / "plane.glb", height=1.0, intensity=10.0, size=8.0)

    def with_extras(name, extras):
        doc = gl.GLTF2().load(str(src))
        doc.extensions["KHR_lights_punctual"]["lights"][0]["extras"] = extras
        doc.save_binary(str(tmp_path / name))
        return tmp_path / name
    ranged, drawn = with_extras("ranged.glb", {"lightbake_range": 2.0}), with_extras(
        "drawn.glb", {"lightbake_range": 2.0, "lightbake_mode": "indirect"})
    scene = load(ranged)
    assert list(scene.lights.range) == [2.0] and list(scene.lighting.lights.range) == [2.0]
    assert list(load(src).lights.range) == [np.inf]
    s = Settings(quality="draft", resolution=32)
    plain, windowed = bake(src, tmp_path / "a" / "o.glb", s), bake(ranged, tmp_path / "b" / "o.glb", s)
    live = windowed.texels.sample_triangle >= 0
    distance = np.linalg.norm(windowed.texels.sample_position - scene.lights.position[0], axis=2)
    far = windowed.texels.valid & np.all(~live | (distance > 2.0), axis=1)  # every sample beyond the range
    near = windowed.texels.valid & np.all(~live | (distance < 1.5), axis=1)
    assert far.sum() > 100 and near.sum() > 10
    assert np.all(windowed.gathered.direct[far] == 0) and np.all(plain.gathered.direct[far] > 0)
    assert np.all(windowed.gathered.direct[near] > 0)
    assert np.all(windowed.gathered.direct[near] < plain.gathered.direct[near])  # the window: (1 - (d/r)^4)^2 < 1
    bake(drawn, tmp_path / "c" / "o.glb", s)
    light_def = gl.GLTF2().load(str(tmp_path / "c" / "o.glb")).extensions["KHR_lights_punctual"]["lights"][0]
    assert light_def["range"] == 2.0 and light_def["extras"]["lightbake"]["mode"] == "indirect"
