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
// Lights: a `baked` light (lightbake's default) is disabled, its light is in
// the lightmap; `indirect` and `realtime` lights stay as the loader made them; a `shadowmask`
// light's colour is multiplied by its channel of the material's shadowmask (issue 29). A drawn
// light is drawn as the bake read it: its intensity times extras.lightbake.intensity_scale
// (Blender files: 1/683 in blender-spec), and a spot with extras.lightbake.spot_model "blender"
// by Cycles' cone on lightmapped materials (cos x smoothstep over (1 - cos outer) x blend,
// blend = 1 - inner / outer; otherwise Babylon's glTF falloff, KHR_lights_punctual's ramp squared).
// Layers: scene.metadata.lightbake.setLayerWeights({night: 1, day: 0}).
// Probes: probeHarmonics(BABYLON, scene, [x, y, z]) samples the scene's extras.lightbake.probes.
// EXR lightmaps (extras.lightbake.lightmap) through Babylon's EXR loader.
// Not yet: directional lightmaps, KTX2 lightmaps, WebGPU.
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

// Babylon's glTF spot falloff with Cycles' cone as a choice (model 1): Babylon gives the ramp's
// scale = 1 / (cos inner - cos outer) and offset = -cos outer x scale, from which the cone comes back.
const GLSL_SPOT = `
float lbSpotFalloff( vec3 lightDirection, vec3 toLight, float scale, float offset, float model ) {
  float c = dot( -lightDirection, toLight );
  float a = clamp( c * scale + offset, 0.0, 1.0 );
  if ( model < 0.5 ) return a * a;
  float co = -offset / scale, ci = min( co + 1.0 / scale, 1.0 );
  float outer = acos( co );
  float spread = ( 1.0 - co ) * ( outer > 0.0 ? 1.0 - acos( ci ) / outer : 0.0 );
  float x = clamp( ( c - co ) / max( spread, 1e-4 ), 0.0, 1.0 );
  return c > co ? c * x * x * ( 3.0 - 2.0 * x ) : 0.0;
}
`;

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

  const MAX_LIGHTS = 4;  // Babylon's default maxSimultaneousLights: the lights a shadowmask covers
  const MAX_LAYERS = 4;

  class LightbakeMaterialPlugin extends BABYLON.MaterialPluginBase {
    constructor(material, rgbm, lightbake) {
      super(material, 'Lightbake', 200, { LB_RGBM: false, LB_BICUBIC: false, LB_SHADOWMASK: false, LB_LAYERS: 0 });
      this.rgbm = rgbm;
      this.lightbake = lightbake;  // {shadowmask: texture|null, layers: [{name, intensity, texture}], weights, file}
      this._enable(true);
    }

    prepareDefines(defines) {
      defines.LB_RGBM = this.rgbm;
      defines.LB_BICUBIC = filter === 'bicubic';
      defines.LB_SHADOWMASK = !!this.lightbake.shadowmask;
      defines.LB_LAYERS = this.lightbake.layers.length;
    }

    getClassName() { return 'LightbakeMaterialPlugin'; }

    isCompatible(shaderLanguage) { return shaderLanguage === BABYLON.ShaderLanguage.GLSL; }

    getSamplers(samplers) {
      samplers.push('lbShadowmask');
      for (let k = 0; k < MAX_LAYERS; k++) samplers.push(`lbLayer${k}`);
    }

    getUniforms() {
      const ubo = [{ name: 'lbLayerScale', size: 4, type: 'vec4' }, { name: 'lbUseLayers', size: 1, type: 'float' }];
      for (let i = 0; i < MAX_LIGHTS; i++) ubo.push({ name: `lbMask${i}`, size: 4, type: 'vec4' });
      for (let i = 0; i < MAX_LIGHTS; i++) ubo.push({ name: `lbSpot${i}`, size: 1, type: 'float' });
      const decl = ['uniform vec4 lbLayerScale;', 'uniform float lbUseLayers;'];
      for (let i = 0; i < MAX_LIGHTS; i++) decl.push(`uniform vec4 lbMask${i};`);
      for (let i = 0; i < MAX_LIGHTS; i++) decl.push(`uniform float lbSpot${i};`);
      return { ubo, fragment: decl.join('\n') };
    }

    bindForSubMesh(uniformBuffer, scene, engine, subMesh) {
      const lb = this.lightbake;
      if (lb.layers.length) {
        const scale = [0, 0, 0, 0];
        lb.layers.forEach((l, k) => {
          uniformBuffer.setTexture(`lbLayer${k}`, l.texture);
          // the layer sum is multiplied by the lightmap's level after this fetch
          scale[k] = lb.weights ? (lb.weights[l.name] ?? 0) * l.intensity / lb.level : 0;
        });
        uniformBuffer.updateFloat4('lbLayerScale', ...scale);
        uniformBuffer.updateFloat('lbUseLayers', lb.weights ? 1 : 0);
      }
      // Babylon's light{X} of this mesh is mesh.lightSources[X]: its spot cone model
      const sources = subMesh.getMesh().lightSources || [];
      for (let i = 0; i < MAX_LIGHTS; i++) {
        const m = sources[i] && sources[i].metadata && sources[i].metadata.lightbakeSpotModel;
        uniformBuffer.updateFloat(`lbSpot${i}`, m === 1 ? 1 : 0);
      }
      if (lb.shadowmask) {
        uniformBuffer.setTexture('lbShadowmask', lb.shadowmask);
        // and a one-hot selector of its shadowmask channel
        for (let i = 0; i < MAX_LIGHTS; i++) {
          const m = sources[i] && sources[i].metadata && sources[i].metadata.lightbakeShadowmask;
          const v = [0, 0, 0, 0];
          if (m && m.file === lb.file && m.channel >= 0 && m.channel < 4) v[m.channel] = 1;
          uniformBuffer.updateFloat4(`lbMask${i}`, ...v);
        }
      }
    }

    getCustomCode(shaderType) {
      if (shaderType !== 'fragment') return null;
      const layers = [0, 1, 2, 3].map((k) => `#if LB_LAYERS > ${k}\nlbSum += lbDecode( lbFetch( lbLayer${k}, vLightmapUV ) ) * lbLayerScale[ ${k} ];\n#endif`).join('\n');
      const code = {
        CUSTOM_FRAGMENT_DEFINITIONS: GLSL_FETCH + GLSL_SPOT + `
vec3 lbDecode( vec4 t ) {
#ifdef LB_RGBM
  return t.rgb * t.a;
#else
  return t.rgb;
#endif
}
#ifdef LB_SHADOWMASK
uniform sampler2D lbShadowmask;
float lbMask( vec4 sel ) { return dot( texture( lbShadowmask, vLightmapUV ), sel ) + 1.0 - dot( sel, vec4( 1.0 ) ); }
#endif
#if LB_LAYERS > 0
uniform sampler2D lbLayer0;
#endif
#if LB_LAYERS > 1
uniform sampler2D lbLayer1;
#endif
#if LB_LAYERS > 2
uniform sampler2D lbLayer2;
#endif
#if LB_LAYERS > 3
uniform sampler2D lbLayer3;
#endif
`,
        '!vec4 lightmapColor=TEXRD\\(lightmapSampler,vLightmapUV\\+uvOffset\\);':
          `vec4 lightmapColor=vec4(lbDecode(lbFetch(lightmapSampler,vLightmapUV+uvOffset)),1.0);
#if LB_LAYERS > 0
if (lbUseLayers > 0.5) { vec3 lbSum = vec3(0.0);
${layers}
lightmapColor.rgb = lbSum; }
#endif`,
        // lightbake's lightmap is irradiance / pi: a Lambertian surface shows albedo x it (the base
        // colour, before Babylon's reflectivity block takes its specular share off the diffuse).
        // a spot's cone as the bake drew it (lbSpotFalloff), light{X} by its index; the ';' in the match
        // (Babylon drops the line a replacement's trailing newline leaves it alone on)
        '!computeDirectionalLightFalloff_GLTF\\(light(\\d+)\\.vLightDirection\\.xyz,preInfo(\\d*)\\.L,light\\d+\\.vLightFalloff\\.z,light\\d+\\.vLightFalloff\\.w\\);':
          'lbSpotFalloff(light$1.vLightDirection.xyz,preInfo$2.L,light$1.vLightFalloff.z,light$1.vLightFalloff.w,lbSpot$1);',
        '!finalColor\\.rgb\\+=lightmapColor\\.rgb;': 'finalColor.rgb+=lightmapColor.rgb*albedoOpacityOut.surfaceAlbedo.rgb;',
        '!finalColor=vec4\\(finalColor\\.rgb\\+lightmapColor\\.rgb,finalColor\\.a\\);':
          'finalColor=vec4(finalColor.rgb+lightmapColor.rgb*albedoOpacityOut.surfaceAlbedo.rgb,finalColor.a);',
      };
      // a shadowmask light's colour times its channel, per pixel, before Babylon lights with it
      for (let i = 0; i < MAX_LIGHTS; i++) code[`CUSTOM_LIGHT${i}_COLOR`] = `#ifdef LB_SHADOWMASK\ndiffuse${i}.rgb *= lbMask( lbMask${i} );\n#endif`;
      return code;
    }
  }

  class LightbakeExtension {
    constructor(loader) {
      this.name = NAME;
      this.enabled = true;  // also for --lightmap-format exr files, which use no MOZ_lightmap
      this.order = 100;
      this._loader = loader;
      this._materials = [];
    }

    dispose() { this._loader = null; }

    loadMaterialPropertiesAsync(context, material, babylonMaterial) {
      const exr = lightbakeExtras(material).nested.lightmap;
      if (!(material.extensions && material.extensions[NAME]) && typeof exr === 'string' && babylonMaterial instanceof BABYLON.PBRMaterial) {
        return this._exrMaterial(context, material, babylonMaterial, exr);
      }
      return GLTFLoader.LoadExtensionAsync(context, material, this.name, (extContext, ext) => {
        const extra = lightbakeExtras(material).nested;
        const rgbm = extra.encoding === 'rgbm';
        const jobs = [this._loader.loadMaterialPropertiesAsync(context, material, babylonMaterial)];
        if (babylonMaterial instanceof BABYLON.PBRMaterial) {
          const lb = { shadowmask: null, layers: [], weights: null, level: ext.intensity ?? 1, file: this._loader };
          // 8-bit sRGB, decoded by the GPU before filtering (the loader's sRGB buffer); RGBM is linear.
          const info = { index: ext.index, texCoord: ext.texCoord ?? 1, nonColorData: rgbm };
          jobs.push(this._loader.loadTextureInfoAsync(extContext, info, (tex) => {
            tex.coordinatesIndex = ext.texCoord ?? 1;
            if (rgbm) tex.gammaSpace = false;
            tex.level = lb.level;
            babylonMaterial.lightmapTexture = tex;
            babylonMaterial.useLightmapAsShadowmap = false;
          }));
          if (extra.shadowmask && extra.shadowmask.index !== undefined) {
            jobs.push(this._loader.loadTextureInfoAsync(`${context}/extras/lightbake/shadowmask`,
              { index: extra.shadowmask.index, texCoord: 1, nonColorData: true }, (tex) => { lb.shadowmask = tex; }));
          }
          const layers = Array.isArray(extra.layers) ? extra.layers.filter((l) => l && l.index !== undefined).slice(0, MAX_LAYERS) : [];
          layers.forEach((l, k) => {
            lb.layers.push({ name: String(l.name), intensity: l.intensity ?? 1, texture: null });
            jobs.push(this._loader.loadTextureInfoAsync(`${context}/extras/lightbake/layers/${k}`,
              { index: l.index, texCoord: 1, nonColorData: rgbm }, (tex) => { lb.layers[k].texture = tex; }));
          });
          babylonMaterial.lightbakePlugin = new LightbakeMaterialPlugin(babylonMaterial, rgbm, lb);
          this._materials.push(babylonMaterial);
        }
        return Promise.all(jobs).then(() => {});
      });
    }

    // --lightmap-format exr: no 8-bit image; extras.lightbake.lightmap names the float EXR beside the file.
    async _exrMaterial(context, material, babylonMaterial, name) {
      await this._loader.loadMaterialPropertiesAsync(context, material, babylonMaterial);
      const scene = this._loader.babylonScene;
      const tex = await new Promise((resolve, reject) => {
        const t = new BABYLON.Texture(this._loader.rootUrl + name, scene, {
          noMipmap: true, invertY: false, samplingMode: BABYLON.Texture.BILINEAR_SAMPLINGMODE,
          onLoad: () => resolve(t), onError: (message) => reject(new Error(`${context}: ${name}: ${message}`)),
        });
      });
      tex.coordinatesIndex = 1;
      tex.gammaSpace = false;
      tex.level = 1;
      tex.wrapU = tex.wrapV = BABYLON.Texture.CLAMP_ADDRESSMODE;
      tex.vScale = -1;
      tex.vOffset = 1;  // Babylon's EXR loader hands rows bottom-up; lightbake's EXR row 0 is glTF's v = 0 (README)
      babylonMaterial.lightmapTexture = tex;
      babylonMaterial.useLightmapAsShadowmap = false;
      const lb = { shadowmask: null, layers: [], weights: null, level: 1, file: this._loader };
      babylonMaterial.lightbakePlugin = new LightbakeMaterialPlugin(babylonMaterial, false, lb);
      this._materials.push(babylonMaterial);
    }

    onReady() {
      const gltf = this._loader.gltf;
      const lightDefs = (gltf.extensions && gltf.extensions.KHR_lights_punctual && gltf.extensions.KHR_lights_punctual.lights) || [];
      const lights = [];
      const scaled = new Set();  // a light placed by two nodes is one Babylon light: scaled once
      for (const node of gltf.nodes || []) {
        const ref = node.extensions && node.extensions.KHR_lights_punctual;
        if (!ref || !lightDefs[ref.light]) continue;
        const def = lightDefs[ref.light];
        const { mode, channel, scale, spotModel } = lightMode(def, node);
        const light = def._babylonLight;
        if (light && mode === 'baked') light.setEnabled(false);  // its light is in the lightmap
        else if (light && !scaled.has(light)) { light.intensity *= scale; scaled.add(light); }  // the intensity the bake used (a Blender file's: Blender's units)
        if (light && spotModel) light.metadata = Object.assign(light.metadata || {}, { lightbakeSpotModel: 1 });
        if (light && mode === 'shadowmask' && channel !== null) {
          light.metadata = Object.assign(light.metadata || {}, { lightbakeShadowmask: { file: this._loader, channel } });
        }
        lights.push({ light, mode, channel });
      }
      const sceneDef = (gltf.scenes || [])[gltf.scene || 0];
      const probes = lightbakeExtras(sceneDef).nested.probes || null;
      const materials = this._materials;
      const layerNames = [...new Set(materials.flatMap((m) => m.lightbakePlugin.lightbake.layers.map((l) => l.name)))];
      this._loader.babylonScene.metadata = Object.assign(this._loader.babylonScene.metadata || {}, {
        lightbake: {
          lights, probes, layers: layerNames,
          /** weights {name: w}: the lightmap becomes sum_k w_k layer_k (a layer not named: 0); null: the full bake. */
          setLayerWeights(weights) {
            for (const m of materials) m.lightbakePlugin.lightbake.weights = weights == null ? null : { ...weights };
          },
        },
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
