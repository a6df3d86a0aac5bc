// lightbake-three: a GLTFLoader plugin that draws lightbake's output as lightbake's viewer does.
//   loader.register((parser) => new LightbakePlugin(parser, { lightmapFilter: 'bicubic' }));
// What it reads (lightbake's README, "Output conventions", and issue 29's lighting modes):
//   MOZ_lightmap {index, texCoord, intensity}: 8-bit sRGB (value / intensity), RGBM
//     (extras.lightbake.encoding = "rgbm": value = rgb * a * intensity, linear), KTX2 through the
//     GLTFLoader's KHR_texture_basisu (give the loader a KTX2Loader), or an EXR named by
//     extras.lightbake.lightmap (EXRLoader). The map holds E / pi: three.js wants irradiance, so
//     the intensity is multiplied by pi.
//   occlusionTexture (--ao): GLTFLoader already makes it the aoMap on channel 1; this plugin keeps
//     the lightmap out of it (the lightmap holds its own occlusion), so AO darkens only the
//     engine's own ambient light.
//   extras.lightbake.directional (--directional): E_c(n')/pi = L0_c max(0, 1 + u_c . (n' - n)).
//   extras.lightbake.shadowmask {index, texCoord} and lights' extras.lightbake.mode /
//     shadowmask_channel: `baked` lights are hidden (their light is in the map), `indirect` and
//     `realtime` lights are drawn as plain lights, `shadowmask` lights have their direct light
//     multiplied by their channel of the material's shadowmask. A drawn light is drawn as the bake
//     read it: its intensity times extras.lightbake.intensity_scale (Blender files: 1/683 in
//     blender-spec), and on lightmapped materials a spot's cone is the bake's: KHR_lights_punctual's
//     squared ramp (three.js's own is a smoothstep), or Cycles' (extras.lightbake.spot_model
//     "blender": cos x smoothstep over (1 - cos outer) x blend, blend = 1 - inner / outer).
//   extras.lightbake.layers [{name, index, intensity}]: gltf.userData.lightbake.setLayerWeights().
//   The scene's extras.lightbake.probes: gltf.userData.lightbake.probes.sample(position, sh).
// Lightmapped materials ignore LightProbes (their indirect light is in the map).
import * as THREE from 'three';
import { EXRLoader } from 'three/addons/loaders/EXRLoader.js';

const MASKED = Symbol('lightbake.shadowmask');  // on a light: {file, channel}
const SPOT_MODEL = Symbol('lightbake.spot_model');  // on a spot light: 1 for Cycles' cone, else KHR's ramp
const LIGHT_TYPES = [['isPointLight', 'Point'], ['isSpotLight', 'Spot'], ['isDirectionalLight', 'Directional']];
const MAX_LAYERS = 4;
// three.js's LightProbe takes radiance coefficients; lightbake's sh9-irradiance holds E/pi:
// band 0 is the same, band 1 divided by 2/3, band 2 by 1/4 (README, "--probes").
const BAND = [1, 2 / 3, 2 / 3, 2 / 3, 0.25, 0.25, 0.25, 0.25, 0.25];

function lightbakeExtras(def) {
  const extras = (def && typeof def.extras === 'object' && def.extras) || {};
  const nested = (typeof extras.lightbake === 'object' && extras.lightbake) || {};
  return { nested, flat: extras };
}

// A light's mode and channel: the light's own extras first, then its node's (issue 29).
// The light's intensity_scale and spot_model are the light's own (the bake's reading of its intensity).
function lightMode(lightDef, nodeDef) {
  let mode, channel;
  for (const def of [lightDef, nodeDef]) {
    const { nested, flat } = lightbakeExtras(def);
    mode ??= nested.mode ?? flat.lightbake_mode;
    channel ??= nested.shadowmask_channel ?? flat.lightbake_shadowmask_channel;
  }
  const { nested, flat } = lightbakeExtras(lightDef);
  const scale = nested.intensity_scale ?? flat.lightbake_intensity_scale;
  return { mode: mode ?? 'baked', channel: Number.isInteger(channel) ? channel : null,
    scale: Number.isFinite(scale) && scale >= 0 ? scale : 1, spotModel: (nested.spot_model ?? flat.lightbake_spot_model) === 'blender' ? 1 : 0 };
}

const GLSL_HEAD = /* glsl */`
uniform float lbIntensity;
#ifdef LB_DIRECTIONAL
uniform sampler2D lbDirR; uniform sampler2D lbDirG; uniform sampler2D lbDirB;
uniform vec3 lbDirScale[3]; uniform vec3 lbDirBias[3];
#endif
#ifdef LB_SHADOWMASK
uniform sampler2D lbShadowmask;
#if NUM_POINT_LIGHTS > 0
uniform vec4 lbMaskPoint[ NUM_POINT_LIGHTS ];
#endif
#if NUM_SPOT_LIGHTS > 0
uniform vec4 lbMaskSpot[ NUM_SPOT_LIGHTS ];
#endif
#if NUM_DIR_LIGHTS > 0
uniform vec4 lbMaskDirectional[ NUM_DIR_LIGHTS ];
#endif
#endif
#if NUM_SPOT_LIGHTS > 0
uniform float lbSpotModel[ NUM_SPOT_LIGHTS ];
#endif
#if LB_LAYERS > 0
uniform bool lbUseLayers; uniform float lbLayerScale[ LB_LAYERS ];
uniform sampler2D lbLayer0;
#if LB_LAYERS > 1
uniform sampler2D lbLayer1;
#endif
#if LB_LAYERS > 2
uniform sampler2D lbLayer2;
#endif
#if LB_LAYERS > 3
uniform sampler2D lbLayer3;
#endif
#endif
// Cubic B-spline weights of the 4 texels around a sample at fraction v (Godot 4.3's bicubic
// lightmap fetch; GPU Gems 2, ch. 20): 4 bilinear taps instead of 16 point ones.
vec4 lbCubic( float v ) {
  vec4 n = vec4( 1.0, 2.0, 3.0, 4.0 ) - v;
  vec4 s = n * n * n;
  float x = s.x, y = s.y - 4.0 * s.x, z = s.z - 4.0 * s.y + 6.0 * s.x;
  return vec4( x, y, z, 6.0 - x - y - z ) * ( 1.0 / 6.0 );
}
vec4 lbFetch( sampler2D tex, vec2 uv ) {
#ifdef LB_BICUBIC
  vec2 size = vec2( textureSize( tex, 0 ) );
  vec2 p = uv * size - 0.5;
  vec2 f = fract( p );
  p -= f;
  vec4 xc = lbCubic( f.x ), yc = lbCubic( f.y );
  vec4 s = vec4( xc.xz + xc.yw, yc.xz + yc.yw );
  vec4 o = ( p.xxyy + vec2( -0.5, 1.5 ).xyxy + vec4( xc.yw, yc.yw ) / s ) / size.xxyy;
  vec4 s0 = texture2D( tex, o.xz ), s1 = texture2D( tex, o.yz ), s2 = texture2D( tex, o.xw ), s3 = texture2D( tex, o.yw );
  float sx = s.x / ( s.x + s.y ), sy = s.z / ( s.z + s.w );
  return mix( mix( s3, s2, sx ), mix( s1, s0, sx ), sy );
#else
  return texture2D( tex, uv );
#endif
}
vec3 lbDecode( vec4 t ) {
#ifdef LB_RGBM
  return t.rgb * t.a;
#else
  return t.rgb;
#endif
}
#ifdef LB_SHADOWMASK
// sel: one-hot the light's channel, or zero for a light the mask does not cover.
float lbMask( vec4 sel ) {
  return dot( texture2D( lbShadowmask, vLightMapUv ), sel ) + 1.0 - dot( sel, vec4( 1.0 ) );
}
#endif
`;

// A spot light as the bake lit its lightmap (three.js's getSpotLightInfo with another cone):
// KHR_lights_punctual's clamp((cos - cos outer) / (cos inner - cos outer))^2, or (model 1) Cycles'
// cos x smoothstep(0, (1 - cos outer) blend, cos - cos outer), blend = 1 - inner / outer
// (lightbake's stages.direct.spot_falloff). three.js: coneCos = cos outer, penumbraCos = cos inner.
const GLSL_SPOT = /* glsl */`
#if NUM_SPOT_LIGHTS > 0
void lbSpotLightInfo( const in SpotLight spotLight, const in vec3 geometryPosition, out IncidentLight light, const in float model ) {
  vec3 lVector = spotLight.position - geometryPosition;
  light.direction = normalize( lVector );
  float c = dot( light.direction, spotLight.direction );
  float co = spotLight.coneCos, ci = spotLight.penumbraCos, a;
  if ( model > 0.5 ) {
    float outer = acos( co );
    float spread = ( 1.0 - co ) * ( outer > 0.0 ? 1.0 - acos( min( ci, 1.0 ) ) / outer : 0.0 );
    float x = clamp( ( c - co ) / max( spread, 1e-4 ), 0.0, 1.0 );
    a = c > co ? c * x * x * ( 3.0 - 2.0 * x ) : 0.0;
  } else {
    float x = clamp( ( c - co ) / max( ci - co, 1e-4 ), 0.0, 1.0 );
    a = x * x;
  }
  light.color = spotLight.color * a * getDistanceAttenuation( length( lVector ), spotLight.distance, spotLight.decay );
  light.visible = ( light.color != vec3( 0.0 ) );
}
#endif
`;

// The lightmap's irradiance (lbIrradiance), kept apart from `irradiance` so that the aoMap does
// not darken it a second time; added to the indirect diffuse after <aomap_fragment>.
const GLSL_LIGHTMAP = /* glsl */`
vec3 lbIrradiance = lbDecode( lbFetch( lightMap, vLightMapUv ) ) * lightMapIntensity;
#if LB_LAYERS > 0
if ( lbUseLayers ) {
  lbIrradiance = lbDecode( lbFetch( lbLayer0, vLightMapUv ) ) * lbLayerScale[ 0 ];
#if LB_LAYERS > 1
  lbIrradiance += lbDecode( lbFetch( lbLayer1, vLightMapUv ) ) * lbLayerScale[ 1 ];
#endif
#if LB_LAYERS > 2
  lbIrradiance += lbDecode( lbFetch( lbLayer2, vLightMapUv ) ) * lbLayerScale[ 2 ];
#endif
#if LB_LAYERS > 3
  lbIrradiance += lbDecode( lbFetch( lbLayer3, vLightMapUv ) ) * lbLayerScale[ 3 ];
#endif
}
#endif
#ifdef LB_DIRECTIONAL
{
  vec3 dn = ( vec4( normal - nonPerturbedNormal, 0.0 ) * viewMatrix ).xyz;  // view to world
  vec3 ur = texture2D( lbDirR, vLightMapUv ).rgb * lbDirScale[ 0 ] + lbDirBias[ 0 ];
  vec3 ug = texture2D( lbDirG, vLightMapUv ).rgb * lbDirScale[ 1 ] + lbDirBias[ 1 ];
  vec3 ub = texture2D( lbDirB, vLightMapUv ).rgb * lbDirScale[ 2 ] + lbDirBias[ 2 ];
  lbIrradiance *= max( vec3( 0.0 ), 1.0 + vec3( dot( ur, dn ), dot( ug, dn ), dot( ub, dn ) ) );
}
#endif
`;

function patchedChunks() {
  const maps = THREE.ShaderChunk.lights_fragment_maps.replace(/#ifdef USE_LIGHTMAP[\s\S]*?#endif/, GLSL_LIGHTMAP);
  let begin = THREE.ShaderChunk.lights_fragment_begin
    .replace(/irradiance \+= getLightProbeIrradiance\( lightProbe, geometryNormal \);/, '');
  begin = begin
    .replace('getPointLightInfo( pointLight, geometryPosition, directLight );',
      'getPointLightInfo( pointLight, geometryPosition, directLight );\n#ifdef LB_SHADOWMASK\ndirectLight.color *= lbMask( lbMaskPoint[ i ] );\n#endif')
    .replace('getSpotLightInfo( spotLight, geometryPosition, directLight );',
      'lbSpotLightInfo( spotLight, geometryPosition, directLight, lbSpotModel[ i ] );\n#ifdef LB_SHADOWMASK\ndirectLight.color *= lbMask( lbMaskSpot[ i ] );\n#endif')
    .replace('getDirectionalLightInfo( directionalLight, directLight );',
      'getDirectionalLightInfo( directionalLight, directLight );\n#ifdef LB_SHADOWMASK\ndirectLight.color *= lbMask( lbMaskDirectional[ i ] );\n#endif');
  return { maps, begin };
}

// The lights three.js's WebGLLights will see this frame, per type, in its order: visible lights
// in scene-graph order whose layers the camera sees, shadow-casting then textured ones first.
function lightOrder(scene, camera) {
  const found = [];
  (function walk(o) {
    if (!o.visible) return;
    if (o.isLight && o.layers.test(camera.layers)) found.push(o);
    for (const c of o.children) walk(c);
  })(scene);
  found.sort((a, b) => (b.castShadow ? 2 : 0) - (a.castShadow ? 2 : 0) + (b.map ? 1 : 0) - (a.map ? 1 : 0));
  const out = { Point: [], Spot: [], Directional: [] };
  for (const l of found) for (const [flag, name] of LIGHT_TYPES) if (l[flag]) out[name].push(l);
  return out;
}

/** Trilinear interpolation of lightbake's probe grid (README, "--probes"), over valid probes. */
export class LightbakeProbes {
  constructor(doc) {
    this.doc = doc;
    this.origin = new THREE.Vector3(...doc.origin);
    this.spacing = doc.spacing;
    this.dims = doc.dims;
    this.valid = doc.probes.map((p) => !!p.valid);
    if (!this.valid.some((v) => v)) throw new Error('lightbake-three: every light probe is invalid (inside geometry)');
  }

  /** Irradiance SH (E/pi) at `position` as a (9, 3) array: the 8 probes of its grid cell (clamped
   * to the grid), weights renormalised over the valid ones; the nearest valid probe if none is. */
  irradiance(position) {
    const d = this.dims, f = [], i0 = [], t = [];
    const p = [position.x, position.y, position.z], o = [this.origin.x, this.origin.y, this.origin.z];
    for (let a = 0; a < 3; a++) {
      f[a] = Math.min(Math.max((p[a] - o[a]) / this.spacing, 0), d[a] - 1);
      i0[a] = Math.min(Math.floor(f[a]), Math.max(d[a] - 2, 0));
      t[a] = f[a] - i0[a];
    }
    const acc = Array.from({ length: 9 }, () => [0, 0, 0]);
    let total = 0;
    for (let c = 0; c < 8; c++) {
      const corner = [c & 1, (c >> 1) & 1, (c >> 2) & 1];
      const idx = corner.map((k, a) => Math.min(i0[a] + k, d[a] - 1));
      const w = corner.reduce((m, k, a) => m * (k ? t[a] : 1 - t[a]), 1);
      const n = idx[0] + d[0] * (idx[1] + d[1] * idx[2]);
      if (!this.valid[n] || w <= 0) continue;
      const sh = this.doc.probes[n].sh;
      for (let i = 0; i < 9; i++) for (let k = 0; k < 3; k++) acc[i][k] += w * sh[i][k];
      total += w;
    }
    if (total > 0) return acc.map((v) => v.map((x) => x / total));
    let best = -1, bestD = Infinity;
    this.doc.probes.forEach((q, n) => {
      const dd = position.distanceTo(new THREE.Vector3(...q.position));
      if (this.valid[n] && dd < bestD) { bestD = dd; best = n; }
    });
    return this.doc.probes[best].sh.map((v) => v.slice());
  }

  /** Fills `target` (a THREE.SphericalHarmonics3, new if none) with radiance coefficients for a
   * THREE.LightProbe at `position` (world space, the glTF scene's frame). */
  sample(position, target = new THREE.SphericalHarmonics3()) {
    const sh = this.irradiance(position);
    for (let i = 0; i < 9; i++) target.coefficients[i].set(sh[i][0] / BAND[i], sh[i][1] / BAND[i], sh[i][2] / BAND[i]);
    return target;
  }
}

export class LightbakePlugin {
  /** options.lightmapFilter: 'bicubic' (default) or 'bilinear'. */
  constructor(parser, options = {}) {
    this.parser = parser;
    this.name = 'MOZ_lightmap';
    this.filter = options.lightmapFilter ?? 'bicubic';
    if (this.filter !== 'bicubic' && this.filter !== 'bilinear') {
      throw new Error(`lightbake-three: lightmapFilter must be 'bicubic' or 'bilinear', not ${this.filter}`);
    }
    this.exrLoader = options.exrLoader ?? null;
  }

  async afterRoot(gltf) {
    const parser = this.parser, json = parser.json;
    const file = {};  // identifies this file's lights for its materials' shadowmasks
    const lights = this._lights(gltf, file);
    const layerMaterials = [];
    const pending = [];
    const done = new Set();
    for (const scene of gltf.scenes) {
      scene.traverse((obj) => {
        if (!obj.isMesh) return;
        for (const material of Array.isArray(obj.material) ? obj.material : [obj.material]) {
          const assoc = parser.associations.get(material);
          if (!assoc || assoc.materials === undefined) continue;
          const def = json.materials[assoc.materials];
          const ext = def.extensions && def.extensions.MOZ_lightmap;
          const extra = lightbakeExtras(def).nested;
          if (!ext && !extra.lightmap) continue;
          if (!('lightMap' in material)) continue;  // an unlit material keeps its colours
          if (!done.has(material)) {
            done.add(material);
            pending.push(this._material(material, def, ext, extra, file, layerMaterials));
          }
          obj.onBeforeRender = lightUpdater(material, file);
        }
      });
    }
    await Promise.all(pending);
    const sceneDef = (json.scenes || [])[json.scene || 0];
    const probesDoc = lightbakeExtras(sceneDef).nested.probes;
    const lb = {
      lights,
      probes: probesDoc ? new LightbakeProbes(probesDoc) : null,
      layers: [...new Set(layerMaterials.flatMap((m) => m.userData.lightbakeLayers.map((l) => l.name)))],
      /** weights {name: w}: the lightmap becomes sum_k w_k layer_k (a layer not named: 0); null: the full bake. */
      setLayerWeights(weights) {
        for (const m of layerMaterials) {
          const u = m.userData.lightbakeUniforms;
          u.lbUseLayers.value = weights != null;
          m.userData.lightbakeLayers.forEach((l, k) => {
            u.lbLayerScale.value[k] = weights != null ? (weights[l.name] ?? 0) * l.intensity * Math.PI : 0;
          });
        }
      },
    };
    gltf.userData.lightbake = lb;
    gltf.setLayerWeights = lb.setLayerWeights;
  }

  // Hides baked lights; records each shadowmask light's channel.
  _lights(gltf, file) {
    const parser = this.parser, json = parser.json;
    const lightDefs = (json.extensions && json.extensions.KHR_lights_punctual && json.extensions.KHR_lights_punctual.lights) || [];
    const out = [];
    for (const scene of gltf.scenes) {
      scene.traverse((obj) => {
        if (!obj.isLight || obj.isAmbientLight || obj.isLightProbe) return;
        let node = obj;  // the light itself, or the node's object it hangs from
        while (node && !(parser.associations.get(node) && parser.associations.get(node).nodes !== undefined)) node = node.parent;
        if (!node) return;
        const nodeDef = json.nodes[parser.associations.get(node).nodes];
        const index = nodeDef.extensions && nodeDef.extensions.KHR_lights_punctual && nodeDef.extensions.KHR_lights_punctual.light;
        if (index === undefined) return;
        const { mode, channel, scale, spotModel } = lightMode(lightDefs[index], nodeDef);
        if (mode === 'baked') obj.visible = false;  // its light is in the lightmap
        else obj.intensity *= scale;  // the intensity the bake used (a Blender file's: Blender's units)
        obj[SPOT_MODEL] = spotModel;
        if (mode === 'shadowmask' && channel !== null) obj[MASKED] = { file, channel };
        out.push({ light: obj, mode, channel });
      });
    }
    return out;
  }

  async _texture(index, colorSpace) {
    const tex = await this.parser.getDependency('texture', index);
    tex.channel = 1;
    tex.colorSpace = colorSpace;
    tex.needsUpdate = true;
    return tex;
  }

  async _exr(name) {
    const parser = this.parser;
    const url = THREE.LoaderUtils.resolveURL(name, parser.options.path);
    const loader = this.exrLoader ?? new EXRLoader(parser.options.manager).setDataType(THREE.HalfFloatType);
    const tex = await loader.loadAsync(url);
    tex.channel = 1;
    tex.colorSpace = THREE.LinearSRGBColorSpace;
    tex.flipY = true;  // EXRLoader hands rows bottom-up; lightbake's EXR row 0 is glTF's v = 0 (README)
    tex.minFilter = THREE.LinearFilter;
    tex.magFilter = THREE.LinearFilter;
    tex.generateMipmaps = false;
    tex.needsUpdate = true;
    return tex;
  }

  async _material(material, def, ext, extra, file, layerMaterials) {
    const rgbm = extra.encoding === 'rgbm';
    const space = rgbm ? THREE.NoColorSpace : THREE.SRGBColorSpace;
    const uniforms = { lbIntensity: { value: 1 }, lbSpotModel: { value: [] } };
    const defines = { LB_LAYERS: 0 };
    if (this.filter === 'bicubic') defines.LB_BICUBIC = '';
    if (rgbm) defines.LB_RGBM = '';
    const jobs = [];
    if (ext) {
      jobs.push(this._texture(ext.index, space).then((t) => {
        material.lightMap = t;
        // A Lambertian material's indirect diffuse is irradiance x albedo / pi; the map holds E / pi.
        material.lightMapIntensity = (ext.intensity ?? 1) * Math.PI;
      }));
    } else {
      jobs.push(this._exr(extra.lightmap).then((t) => { material.lightMap = t; material.lightMapIntensity = Math.PI; }));
    }
    const dir = extra.directional;
    if (dir && Array.isArray(dir.textures) && dir.textures.length === 3) {
      defines.LB_DIRECTIONAL = '';
      Object.assign(uniforms, { lbDirR: { value: null }, lbDirG: { value: null }, lbDirB: { value: null },
        lbDirScale: { value: dir.scale.map((s) => new THREE.Vector3(...s)) },
        lbDirBias: { value: dir.bias.map((b) => new THREE.Vector3(...b)) } });
      jobs.push(Promise.all(dir.textures.map((i) => this._texture(i, THREE.NoColorSpace))).then((ts) => {
        ts.forEach((t, k) => { uniforms[['lbDirR', 'lbDirG', 'lbDirB'][k]].value = t; });
      }));
    }
    if (extra.shadowmask && extra.shadowmask.index !== undefined) {
      defines.LB_SHADOWMASK = '';
      Object.assign(uniforms, { lbShadowmask: { value: null }, lbMaskPoint: { value: [] }, lbMaskSpot: { value: [] },
        lbMaskDirectional: { value: [] } });
      jobs.push(this._texture(extra.shadowmask.index, THREE.NoColorSpace).then((t) => { uniforms.lbShadowmask.value = t; }));
    }
    const layers = Array.isArray(extra.layers) ? extra.layers.filter((l) => l && l.index !== undefined) : [];
    if (layers.length > MAX_LAYERS) console.warn(`lightbake-three: material ${def.name}: ${layers.length} layers, only the first ${MAX_LAYERS} are drawn`);
    if (layers.length) {
      const used = layers.slice(0, MAX_LAYERS);
      defines.LB_LAYERS = used.length;
      uniforms.lbUseLayers = { value: false };
      uniforms.lbLayerScale = { value: used.map(() => 0) };
      used.forEach((l, k) => {
        uniforms[`lbLayer${k}`] = { value: null };
        jobs.push(this._texture(l.index, space).then((t) => { uniforms[`lbLayer${k}`].value = t; }));
      });
      material.userData.lightbakeLayers = used.map((l) => ({ name: String(l.name), intensity: l.intensity ?? 1 }));
      material.userData.lightbakeUniforms = uniforms;
      layerMaterials.push(material);
    }
    await Promise.all(jobs);
    const { maps, begin } = patchedChunks();
    const previous = material.onBeforeCompile;
    material.defines = Object.assign(material.defines || {}, defines);
    material.userData.lightbakeFile = file;
    material.userData.lightbakeMaskUniforms = uniforms;
    material.onBeforeCompile = (shader, renderer) => {
      if (previous) previous.call(material, shader, renderer);
      Object.assign(shader.uniforms, uniforms);
      shader.fragmentShader = shader.fragmentShader
        .replace('#include <uv_pars_fragment>', '#include <uv_pars_fragment>\n' + GLSL_HEAD)
        .replace('#include <lights_pars_begin>', '#include <lights_pars_begin>\n' + GLSL_SPOT)
        .replace('#include <lights_fragment_begin>', begin)
        .replace('#include <lights_fragment_maps>', maps)
        .replace('#include <aomap_fragment>',
          '#include <aomap_fragment>\nreflectedLight.indirectDiffuse += lbIrradiance * BRDF_Lambert( material.diffuseColor );');
    };
    material.customProgramCacheKey = () => 'lightbake:' + JSON.stringify(defines);
    material.needsUpdate = true;
  }
}

// Before each draw of a lightmapped mesh, in three.js's light order: each spot's cone model and,
// shadowmasked, each light's channel selector.
function lightUpdater(material, file) {
  return function (renderer, scene, camera) {
    const u = material.userData.lightbakeMaskUniforms;
    if (!u) return;
    const order = lightOrder(scene, camera);
    u.lbSpotModel.value = order.Spot.map((l) => l[SPOT_MODEL] ?? 0);
    if (!u.lbMaskPoint) return;
    for (const [, name] of LIGHT_TYPES) {
      u[`lbMask${name}`].value = order[name].map((l) => {
        const m = l[MASKED];
        const v = new THREE.Vector4(0, 0, 0, 0);
        if (m && m.file === file && m.channel >= 0 && m.channel < 4) v.setComponent(m.channel, 1);
        return v;
      });
    }
  };
}
