// lightbake-babylon: a Babylon.js glTF loader extension, registered under MOZ_lightmap, that draws
// lightbake's output as lightbake's viewer does (lightbake's README, "Output conventions").
//   import { registerLightbake } from "lightbake-babylon";
//   registerLightbake(BABYLON, { lightmapFilter: 'bicubic' });   // BABYLON: the babylonjs namespace
// What it sets, per lightmapped PBR material:
//   lightmapTexture (MOZ_lightmap, UV2, level = its intensity, useLightmapAsShadowmap = false),
//   sRGB or RGBM (extras.lightbake.encoding = "rgbm": value = rgb * a * intensity, linear), and a
//   material plugin that multiplies the lightmap by the surface's diffuse albedo (Babylon adds a
//   lightmap as light already reflected; lightbake's holds irradiance / pi) and fetches it bicubic.
//   ambientTexture (--ao): Babylon's glTF loader makes the occlusionTexture the ambientTexture on
//   UV2; it occludes the engine's own ambient and environment light, not the lightmap.
// Lights: a `baked` light (lightbake's default: every light today) is disabled, its light is in
// the lightmap; `indirect` and `realtime` lights stay as the loader made them.
// Probes: getLightbakeProbes(scene) samples the scene's extras.lightbake.probes.
// Not yet: directional lightmaps, the shadowmask of `shadowmask` lights, light layers, EXR/KTX2.
const NAME = 'MOZ_lightmap';

const GLSL_FETCH = `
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
  vec4 s0 = texture( tex, o.xz ), s1 = texture( tex, o.yz ), s2 = texture( tex, o.xw ), s3 = texture( tex, o.yw );
  float sx = s.x / ( s.x + s.y ), sy = s.z / ( s.z + s.w );
  return mix( mix( s3, s2, sx ), mix( s1, s0, sx ), sy );
#else
  return texture( tex, uv );
#endif
}
`;

function lightbakeExtras(def) {
  const extras = (def && typeof def.extras === 'object' && def.extras) || {};
  return { nested: (typeof extras.lightbake === 'object' && extras.lightbake) || {}, flat: extras };
}

function lightMode(lightDef, nodeDef) {
  let mode, channel;
  for (const def of [lightDef, nodeDef]) {
    const { nested, flat } = lightbakeExtras(def);
    mode ??= nested.mode ?? flat.lightbake_mode;
    channel ??= nested.shadowmask_channel ?? flat.lightbake_shadowmask_channel;
  }
  return { mode: mode ?? 'baked', channel: Number.isInteger(channel) ? channel : null };
}

/** The probes' SH at a glTF-space position: trilinear over the valid probes of its grid cell (the
 * nearest valid probe where none is); a (9, 3) array of E/pi coefficients (README, "--probes"),
 * three.js's SphericalHarmonics3 order, glTF axes. */
export function sampleProbes(doc, p) {
  const d = doc.dims, f = [], i0 = [], t = [];
  for (let a = 0; a < 3; a++) {
    f[a] = Math.min(Math.max((p[a] - doc.origin[a]) / doc.spacing, 0), d[a] - 1);
    i0[a] = Math.min(Math.floor(f[a]), Math.max(d[a] - 2, 0));
    t[a] = f[a] - i0[a];
  }
  const acc = Array.from({ length: 9 }, () => [0, 0, 0]);
  let total = 0;
  for (let c = 0; c < 8; c++) {
    const corner = [c & 1, (c >> 1) & 1, (c >> 2) & 1];
    const n = [0, 1, 2].map((a) => Math.min(i0[a] + corner[a], d[a] - 1)).reduce((s, v, a) => s + v * [1, d[0], d[0] * d[1]][a], 0);
    const w = corner.reduce((m, k, a) => m * (k ? t[a] : 1 - t[a]), 1);
    if (!doc.probes[n].valid || w <= 0) continue;
    for (let i = 0; i < 9; i++) for (let k = 0; k < 3; k++) acc[i][k] += w * doc.probes[n].sh[i][k];
    total += w;
  }
  let sh = acc.map((v) => v.map((x) => x / total));
  if (!(total > 0)) {
    let best = null, bestD = Infinity;
    for (const q of doc.probes) {
      const dd = Math.hypot(q.position[0] - p[0], q.position[1] - p[1], q.position[2] - p[2]);
      if (q.valid && dd < bestD) { bestD = dd; best = q; }
    }
    if (!best) throw new Error('lightbake-babylon: every light probe is invalid (inside geometry)');
    sh = best.sh;
  }
  return sh.map((v) => v.slice());
}

export function registerLightbake(BABYLON, options = {}) {
  const filter = options.lightmapFilter ?? 'bicubic';
  if (filter !== 'bicubic' && filter !== 'bilinear') throw new Error(`lightbake-babylon: lightmapFilter must be 'bicubic' or 'bilinear', not ${filter}`);
  const GLTFLoader = BABYLON.GLTF2.GLTFLoader;

  class LightbakeMaterialPlugin extends BABYLON.MaterialPluginBase {
    constructor(material, rgbm) {
      super(material, 'Lightbake', 200, { LB_RGBM: false, LB_BICUBIC: false });
      this.rgbm = rgbm;
      this._enable(true);
    }

    prepareDefines(defines) {
      defines.LB_RGBM = this.rgbm;
      defines.LB_BICUBIC = filter === 'bicubic';
    }

    getClassName() { return 'LightbakeMaterialPlugin'; }

    isCompatible(shaderLanguage) { return shaderLanguage === BABYLON.ShaderLanguage.GLSL; }

    getCustomCode(shaderType) {
      if (shaderType !== 'fragment') return null;
      return {
        CUSTOM_FRAGMENT_DEFINITIONS: GLSL_FETCH,
        '!vec4 lightmapColor=TEXRD\\(lightmapSampler,vLightmapUV\\+uvOffset\\);':
          'vec4 lightmapColor=lbFetch(lightmapSampler,vLightmapUV+uvOffset);\n#ifdef LB_RGBM\nlightmapColor.rgb*=lightmapColor.a;\n#endif',
        // lightbake's lightmap is irradiance / pi: a Lambertian surface shows albedo x it (the base
        // colour, before Babylon's reflectivity block takes its specular share off the diffuse).
        '!finalColor\\.rgb\\+=lightmapColor\\.rgb;': 'finalColor.rgb+=lightmapColor.rgb*albedoOpacityOut.surfaceAlbedo.rgb;',
        '!finalColor=vec4\\(finalColor\\.rgb\\+lightmapColor\\.rgb,finalColor\\.a\\);':
          'finalColor=vec4(finalColor.rgb+lightmapColor.rgb*albedoOpacityOut.surfaceAlbedo.rgb,finalColor.a);',
      };
    }
  }

  class LightbakeExtension {
    constructor(loader) {
      this.name = NAME;
      this.enabled = loader.isExtensionUsed(NAME);
      this.order = 100;
      this._loader = loader;
    }

    dispose() { this._loader = null; }

    loadMaterialPropertiesAsync(context, material, babylonMaterial) {
      return GLTFLoader.LoadExtensionAsync(context, material, this.name, (extContext, ext) => {
        const extra = lightbakeExtras(material).nested;
        const rgbm = extra.encoding === 'rgbm';
        const jobs = [this._loader.loadMaterialPropertiesAsync(context, material, babylonMaterial)];
        if (babylonMaterial instanceof BABYLON.PBRMaterial) {
          // 8-bit sRGB, decoded by the GPU before filtering (the loader's sRGB buffer); RGBM is linear.
          const info = { index: ext.index, texCoord: ext.texCoord ?? 1, nonColorData: rgbm };
          jobs.push(this._loader.loadTextureInfoAsync(extContext, info, (tex) => {
            tex.coordinatesIndex = ext.texCoord ?? 1;
            if (rgbm) tex.gammaSpace = false;
            tex.level = ext.intensity ?? 1;
            babylonMaterial.lightmapTexture = tex;
            babylonMaterial.useLightmapAsShadowmap = false;
          }));
          babylonMaterial.lightbakePlugin = new LightbakeMaterialPlugin(babylonMaterial, rgbm);
        }
        return Promise.all(jobs).then(() => {});
      });
    }

    onReady() {
      const gltf = this._loader.gltf;
      const lightDefs = (gltf.extensions && gltf.extensions.KHR_lights_punctual && gltf.extensions.KHR_lights_punctual.lights) || [];
      const lights = [];
      for (const node of gltf.nodes || []) {
        const ref = node.extensions && node.extensions.KHR_lights_punctual;
        if (!ref || !lightDefs[ref.light]) continue;
        const def = lightDefs[ref.light];
        const { mode, channel } = lightMode(def, node);
        const light = def._babylonLight;
        if (light && mode === 'baked') light.setEnabled(false);  // its light is in the lightmap
        lights.push({ light, mode, channel });
      }
      const sceneDef = (gltf.scenes || [])[gltf.scene || 0];
      const probes = lightbakeExtras(sceneDef).nested.probes || null;
      this._loader.babylonScene.metadata = Object.assign(this._loader.babylonScene.metadata || {}, {
        lightbake: { lights, probes },
      });
    }
  }

  GLTFLoader.RegisterExtension(NAME, (loader) => new LightbakeExtension(loader));
}

/** A BABYLON.SphericalHarmonics for a point (glTF coordinates) of the loaded scene's probes, in
 * Babylon's left-handed world (the glTF loader's root mirrors x). Babylon renders its harmonics as
 * Lambertian radiance (it converts a cube map's to irradiance / pi before drawing): lightbake's
 * E/pi coefficients as they are, with no band factors (three.js's LightProbe needs those). For a
 * mesh: SphericalPolynomial.FromHarmonics(sh) on a reflection texture's sphericalPolynomial. */
export function probeHarmonics(BABYLON, scene, gltfPosition) {
  const doc = scene.metadata && scene.metadata.lightbake && scene.metadata.lightbake.probes;
  if (!doc) throw new Error('lightbake-babylon: the scene has no lightbake probes (bake with --probes)');
  const c = sampleProbes(doc, gltfPosition);
  // Babylon's world is glTF's with x negated: the basis functions odd in x (x, xy, xz) change
  // sign; and Babylon's SH basis carries the Condon-Shortley phase (-y, -x, -yz, -xz; its
  // SH3ylmBasisConstants), three.js's none.
  const sign = [1, -1, 1, 1, -1, -1, 1, 1, 1];
  const flat = c.map((v, i) => v.map((x) => x * sign[i]));
  return BABYLON.SphericalHarmonics.FromArray(flat);
}
