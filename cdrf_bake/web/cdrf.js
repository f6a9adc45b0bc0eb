// cdrf.js: a cdrf-bake asset, loaded by three.js's GLTFLoader, shaded with the CDRF.
//
// Kubo, Dobashi and Morishima 2010: the diffuse term of every direct light is
// f(n.l, sigma) = integral max(cos t, 0) N(n.l angle - t; sigma) dt, sigma = sigma0 |curvature|,
// per colour channel, in place of max(n.l, 0).  A THREE.LightProbe's SH ambient (L2, radiance
// coefficients) goes through the CDRF too: sum_lm A_l(sigma) L_lm Y_lm(n) (Funk-Hecke: the kernel is
// zonal) in place of three's irradiance.  The material's other inputs (base colour, its texture,
// metalness, roughness, normal map, emissive, the specular lobe, AmbientLight, HemisphereLight and
// the environment map) are three's own: the module patches MeshStandardMaterial /
// MeshPhysicalMaterial through onBeforeCompile, so any three.js light (directional, point, spot) works.
//
//   import { applyCdrf } from './cdrf.js';
//   const gltf = await new GLTFLoader().loadAsync('spot/spot.glb');
//   const cdrf = await applyCdrf(gltf);               // reads extras.cdrf, finds the curvature texture
//   scene.add(gltf.scene);
//   cdrf.setSigma0([0.04, 0.025, 0.015]);             // metres, per channel, live
//   cdrf.setEnabled(false);                            // Lambert, for comparison
//
// Everything comes from the asset's own metadata (docs/asset-schema.md, schema cdrf-bake/2):
// * the curvature texture is found by slot (KHR_materials_diffuse_transmission, then
//   KHR_materials_transmission, then KHR_materials_volume unless extras.cdrf.thickness says it holds
//   the thickness map, then extras.cdrf.curvature_texture), with the slot's UV set and
//   KHR_texture_transform, as tools after the bake leave it;
// * the 16-bit curvature PNG is decoded here at full precision (png16.js; a browser's own decoder
//   keeps 8 bits), turned into 1/m with extras.cdrf.png_decode and uploaded as a float texture
//   (32-bit where the GPU filters it linearly, else 16-bit half floats); if the image is not a
//   16-bit PNG any more (re-encoded by a tool), three's 8-bit texture is decoded in the shader;
// * each shading channel reads the scale extras.cdrf.channel_scale names;
// * the LUT (extras.cdrf.textures.lut, an EXR sidecar beside the asset) is loaded with three's
//   EXRLoader and its rows put back in file order (EXRLoader returns them bottom-up); without it
//   (options.lut = null, or the file is not there) the texture-free cdrf_analytic is used.  A material
//   model's table (a --profile / --burley bake: extras.cdrf.profile, lut.v_axis "curvature") is read as
//   the snippet's cdrf_eval_profile_rgb reads it: channel c at |curvature_c| (without the table the analytic
//   shader approximates it by sigma0_m).  A LightProbe's ambient of such a model that is a sum of Gaussians
//   (extras.cdrf.profile, kind "gaussians") is the model's own, a(|kappa|) sum_k w_k E_cdrf(n, sigma_k |kappa|),
//   as the preview shades it: the snippet's cdrf_ambient_sh_profile over the CDRF_PROFILE_* / CDRF_ALBEDO_*
//   constants ambient_profile.js builds from the profile (compiled in as the define CDRF_AMBIENT_PROFILE, so
//   three's program cache tells two models apart); setSigma0 then moves nothing of it.  Any other model (Burley's)
//   keeps the one-Gaussian ambient at its sigma0_m widths, which setSigma0 moves.
// * a material model with a transmission term (extras.cdrf.profile.transmission: tau, ell_m, power) adds
//   the snippet's cdrf_transmission, T_c = tau_c exp(-d / ell_c) max(-n.l, 0)^p_c, to the table's f of each
//   direct light, as the preview does (cdrf_bake.render.preview_thickness): d the thickness map behind the
//   KHR_materials_volume slot that extras.cdrf.thickness flags (its 16-bit PNG decoded here, G x
//   thickness.factor_m metres), fetched bilinearly on the curvature's UVs.  Without the map (a bake whose
//   --outputs left it out) the table alone, and info.transmission.note says so (one console warning).
// * the normal map (normalTexture; GLTFLoader makes it material.normalMap, with the vertex tangents of
//   TANGENT; a mesh without TANGENT, e.g. from Blender's default export, gets MikkTSpace tangents of the
//   map's UV set, as glTF asks of a client, not three's derivative frame) is re-read from its 16-bit PNG
//   at full precision; three's
//   normal_fragment_maps perturbs `normal` before lights_fragment_begin copies it to geometryNormal,
//   so the CDRF's n.l below is the mapped normal's, as in the preview.
// The GLSL is cdrf-bake's own snippet (cdrf_snippet.js, generated from the same templates as
// `cdrf-bake shader`; its table ranges are uniforms set from the LUT's metadata).

import {
  ClampToEdgeWrapping, DataTexture, DataUtils, FloatType, HalfFloatType, LinearFilter, Matrix3,
  NoColorSpace, RGBAFormat, ShaderChunk, Vector3,
} from 'three';
import { EXRLoader } from 'three/addons/loaders/EXRLoader.js';
import * as MikkTSpace from 'three/addons/libs/mikktspace.module.js';
import { computeMikkTSpaceTangents } from 'three/addons/utils/BufferGeometryUtils.js';
import { decodePng } from './png16.js';
import { constBlock } from './ambient_profile.js';
import { CDRF_GLSL, CDRF_GLSL_AMBIENT_PROFILE, CDRF_GLSL_CIRCLE, CDRF_GLSL_TRANSMISSION } from './cdrf_snippet.js';

export const SCHEMA = 'cdrf-bake/2';
const DIFFUSE_LINE = 'reflectedLight.directDiffuse += irradiance * diffuseBRDF * ( 1.0 - F );';
// three r187's lights_fragment_begin: a THREE.LightProbe's L2 SH irradiance (uniform lightProbe[ 9 ],
// radiance coefficients; getLightProbeIrradiance turns the view-space normal to world space)
const PROBE_LINE = 'irradiance += getLightProbeIrradiance( lightProbe, geometryNormal );';
const UV_ATTRIBUTES = ['uv', 'uv1', 'uv2', 'uv3'];  // GLTFLoader's names for TEXCOORD_0..3

/**
 * Turn every material of `gltf` that carries extras.cdrf into a CDRF material, in place.
 * options.lut: URL of the LUT EXR, a THREE.DataTexture holding it, or null for the analytic
 *   shader; default: the asset's own textures.lut beside it (analytic when that cannot be read).
 * options.renderer: the WebGLRenderer, to choose 32-bit float curvature where it filters linearly.
 * options.curvature: 'png' (default: the GLB's embedded 16-bit PNG), 'exr' (the asset's curvature.exr
 *   sidecar, extras.cdrf.textures.curvature_exr) or the URL of a curvature EXR.
 * Returns a controller: { params, materials, uniforms, defines, info, setSigma0, sigma0, setEnabled,
 *   dispose }; patchMaterial(m, controller.uniforms, controller.defines) makes another material share it.
 * info.transmission (only for a material model with a transmission term): { shaded, note[, thickness] }.
 * info.ambient (only for a material table of a sum of Gaussians): 'gaussians', a LightProbe's ambient goes through
 *   the model's Gaussians and albedo factor (the preview's stats env.model).
 */
export async function applyCdrf(gltf, options = {}) {
  const parser = gltf.parser;
  const json = parser.json;
  const targets = cdrfMaterials(gltf);
  if (!targets.length) throw new Error(`no material carries extras.cdrf (${SCHEMA}): not a cdrf-bake asset`);
  const params = targets[0].material.userData.cdrf;
  if (params.schema !== SCHEMA) throw new Error(`extras.cdrf.schema is ${params.schema}, this module reads ${SCHEMA}`);
  const slot = curvatureSlot(json, targets[0].index, params);
  const curvature = options.curvature && options.curvature !== 'png'
    ? await curvatureExr(options.curvature === 'exr' ? exrName(params, parser) : options.curvature, options.renderer)
    : await curvatureTexture(parser, json, slot, params, options.renderer);
  const lut = await loadLut(options, params, parser);
  const uniforms = sharedUniforms(params, slot, curvature, lut);
  const defines = { CDRF: '', CDRF_UV: UV_ATTRIBUTES[slot.texCoord] || 'uv' };
  if (lut.texture) defines.CDRF_LUT = '';
  if (lut.texture && lut.meta.v_axis === 'curvature') defines.CDRF_PROFILE = '';  // a material model's table
  if (lut.meta.domain === 'circle') defines.CDRF_CIRCLE = '';  // cdrf_analytic's domain
  // a material table of a sum of Gaussians: the probe's ambient through the model (the preview's ENV_PROFILE)
  const ambient = 'CDRF_PROFILE' in defines ? constBlock(params.profile) : null;
  if (ambient) defines.CDRF_AMBIENT_PROFILE = ambient.replaceAll('\n', ' ');
  const thickness = 'CDRF_PROFILE' in defines ? await thicknessMap(parser, json, targets[0].index, params, options.renderer)
    : { texture: null, info: null };
  if (thickness.texture) {
    defines.CDRF_TRANSMISSION = '';
    Object.assign(uniforms, transmissionUniforms(params.profile.transmission, thickness));
  }
  const normal = await normalMaps(gltf, targets, options.renderer);
  const materials = [];
  for (const { material } of targets) {
    patchMaterial(material, uniforms, defines);
    materials.push(material);
  }
  return {
    params, materials, uniforms, defines,
    info: { curvature: curvature.kind, lut: lut.kind, texCoord: slot.texCoord, slot: slot.name, normal_map: normal.kind,
            ...(thickness.info ? { transmission: thickness.info } : {}),
            ...(ambient ? { ambient: 'gaussians' } : {}) },
    setSigma0(s) { uniforms.cdrfSigma0.value.fromArray(s); },
    get sigma0() { return uniforms.cdrfSigma0.value.toArray(); },
    setEnabled(on) { uniforms.cdrfOn.value = on ? 1 : 0; },
    dispose() {
      curvature.texture.dispose(); if (lut.owned) lut.texture.dispose(); normal.dispose();
      if (thickness.owned) thickness.texture.dispose();
    },
  };
}

/** The normal maps of `targets` (GLTFLoader set material.normalMap from normalTexture, with its UV channel,
 * KHR_texture_transform, normalScale and, for a mesh without TANGENT, normalScale.y negated for three's
 * derivative tangents) at the PNG's full 16 bits: the browser's decode keeps 8 (a 0.2 degree step in the
 * normal), the preview shades with 16.  { kind, dispose }; kind null without a normal map. */
async function normalMaps(gltf, targets, renderer) {
  const parser = gltf.parser;
  const made = new Map();  // three's texture -> ours, shared as GLTFLoader shares it
  let bits = null;
  for (const { material, index } of targets) {
    const map = material.normalMap;
    const def = index !== null ? (parser.json.materials || [])[index] : null;
    if (!map || !def || !def.normalTexture) continue;
    if (!made.has(map)) made.set(map, await fullPrecision(parser, map, def.normalTexture.index, renderer));
    const ours = made.get(map);
    bits = bits || ours.kind;
    material.normalMap = ours.texture;
  }
  if (!bits) return { kind: null, dispose() {} };
  const rebuilt = rebuildTangents(gltf, targets);
  const frame = rebuilt ? 'MikkTSpace tangents rebuilt' : 'vertex tangents';
  return { kind: `${bits}, ${frame}`, dispose() { for (const t of made.values()) if (t.texture.isDataTexture) t.texture.dispose(); } };
}

/** Meshes of `targets` whose material has a normal map but whose geometry no TANGENT: GLTFLoader would shade
 * them in three's per-pixel derivative frame (normalScale.y negated for it), not the MikkTSpace frame the
 * map was baked in.  Each such geometry is replaced by a non-indexed copy with MikkTSpace tangents of the
 * map's UV set (three's port of the reference implementation), and the material's normalScale.y is given
 * back its sign.  Returns how many meshes it rebuilt. */
function rebuildTangents(gltf, targets) {
  const meshes = [];
  gltf.scene.traverse((o) => {
    if (o.isMesh && !o.geometry.attributes.tangent && o.material && o.material.normalMap
        && targets.some((t) => t.material === o.material)) meshes.push(o);
  });
  const copies = new Map(), flipped = new Set();
  for (const mesh of meshes) {
    if (!copies.has(mesh.geometry)) {
      const g = mesh.geometry.index ? mesh.geometry.toNonIndexed() : mesh.geometry.clone();
      const channel = mesh.material.normalMap.channel || 0;
      const own = g.attributes.uv;
      g.setAttribute('uv', g.attributes[channel ? `uv${channel}` : 'uv']);
      computeMikkTSpaceTangents(g, MikkTSpace);
      if (own) g.setAttribute('uv', own); else g.deleteAttribute('uv');
      copies.set(mesh.geometry, g);
    }
    mesh.geometry = copies.get(mesh.geometry);
    if (!flipped.has(mesh.material)) {  // GLTFLoader's clone for derivative tangents: undo its negation
      flipped.add(mesh.material);
      mesh.material.normalScale.y *= -1;
    }
  }
  return meshes.length;
}

/** { texture, kind }: three's normal map texture `map` (of glTF texture `index`) as a float texture of its
 * 16-bit PNG, with map's UV channel and transform, or `map` itself when the image is not a 16-bit PNG. */
async function fullPrecision(parser, map, index, renderer) {
  const bytes = await imageBytes(parser, parser.json, index);
  const png = bytes ? await decodePng(bytes).catch(() => null) : null;
  if (!png || png.depth !== 16 || png.channels < 3) return { texture: map, kind: '8-bit (three\'s own decode)' };
  const n = png.width * png.height, c = png.channels;
  const values = new Float32Array(4 * n);
  for (let i = 0; i < n; i++) {
    for (let k = 0; k < 3; k++) values[4 * i + k] = png.data[c * i + k] / 65535;
    values[4 * i + 3] = 1;
  }
  const float = floatLinear(renderer);
  const texture = float
    ? new DataTexture(values, png.width, png.height, RGBAFormat, FloatType)
    : new DataTexture(halves(values), png.width, png.height, RGBAFormat, HalfFloatType);
  asData(texture);
  texture.flipY = false;  // glTF's v = 0 is the image's first row, as GLTFLoader uploads it
  texture.channel = map.channel;
  texture.offset.copy(map.offset);
  texture.repeat.copy(map.repeat);
  texture.rotation = map.rotation;
  texture.center.copy(map.center);
  texture.matrixAutoUpdate = map.matrixAutoUpdate;
  texture.matrix.copy(map.matrix);
  texture.wrapS = map.wrapS;
  texture.wrapT = map.wrapT;
  return { texture, kind: float ? '16-bit PNG as 32-bit float' : '16-bit PNG as half float' };
}

/** Patch one MeshStandardMaterial / MeshPhysicalMaterial so its direct diffuse term is the CDRF. */
export function patchMaterial(material, uniforms, defines) {
  if (!material.isMeshStandardMaterial) throw new Error(`${material.type} is not a MeshStandardMaterial`);
  // the asset's 0.1 % transmission and volume only carry the curvature texture for other tools
  if (material.isMeshPhysicalMaterial) { material.transmission = 0; material.thickness = 0; }
  const key = Object.keys(defines).sort().map((k) => `${k}=${defines[k]}`).join(';');
  material.onBeforeCompile = (shader) => {
    Object.assign(shader.uniforms, uniforms);
    shader.defines = { ...(shader.defines || {}), ...defines };
    shader.vertexShader = shader.vertexShader
      .replace('#include <uv_pars_vertex>', `#include <uv_pars_vertex>\n${VERTEX_PARS}`)
      .replace('#include <uv_vertex>', '#include <uv_vertex>\n\tvCdrfUv = ( cdrfUvTransform * vec3( CDRF_UV, 1.0 ) ).xy;');
    const lights = ShaderChunk.lights_physical_pars_fragment;
    if (!lights.includes(DIFFUSE_LINE)) throw new Error('this three.js version has another lights_physical_pars_fragment');
    const begin = ShaderChunk.lights_fragment_begin;
    if (!begin.includes(PROBE_LINE)) throw new Error('this three.js version has another lights_fragment_begin');
    shader.fragmentShader = shader.fragmentShader
      .replace('#include <common>', `#include <common>\n${'CDRF_CIRCLE' in defines ? CDRF_GLSL_CIRCLE : CDRF_GLSL}\n`
               + `${'CDRF_AMBIENT_PROFILE' in defines ? `${CDRF_GLSL_AMBIENT_PROFILE}\n` : ''}`
               + `${'CDRF_TRANSMISSION' in defines ? `${CDRF_GLSL_TRANSMISSION}\n${TRANSMISSION_PARS}\n` : ''}${FRAGMENT_PARS}`)
      .replace('#include <lights_physical_pars_fragment>', `${lights.replace(DIFFUSE_LINE, DIFFUSE_CDRF)}\n${PROBE_PARS}`)
      .replace('#include <lights_fragment_begin>', `${SIGMA_FRAGMENT}\n${begin.replace(PROBE_LINE, PROBE_CDRF)}`);
  };
  material.customProgramCacheKey = () => `cdrf:${key}`;
  material.needsUpdate = true;
}

const VERTEX_PARS = /* glsl */`
#if defined( CDRF ) && !defined( USE_UV1 )
attribute vec2 uv1;
#endif
#if defined( CDRF ) && !defined( USE_UV2 )
attribute vec2 uv2;
#endif
#if defined( CDRF ) && !defined( USE_UV3 )
attribute vec2 uv3;
#endif
uniform mat3 cdrfUvTransform;
varying vec2 vCdrfUv;`;

const FRAGMENT_PARS = /* glsl */`
uniform sampler2D cdrfCurvature;   // R, G, B: curvature at scales 0, 1, 2 (decoded: 1/m)
uniform vec3 cdrfDecodeScale;      // texel -> 1/m: offset + scale * texel (1, 0 for a decoded texture)
uniform vec3 cdrfDecodeOffset;
uniform vec3 cdrfChannelScale;     // the scale index each shading channel R, G, B reads
uniform vec3 cdrfSigma0;           // metres, per channel
uniform float cdrfOn;              // 1: CDRF, 0: Lambert
#ifdef CDRF_LUT
uniform sampler2D cdrfLut;
#endif
varying vec2 vCdrfUv;
vec3 cdrfSigma;                    // per channel, radians: set before the lights
vec3 cdrfKappa;                    // per channel |curvature|, 1/m: a material table's axis
vec3 cdrfDiffuse( float n_dot_l ) {
	if ( cdrfOn < 0.5 ) return vec3( saturate( n_dot_l ) );
#if defined( CDRF_PROFILE )
	// cdrf_eval_profile_rgb: channel c of the material table at that channel's |curvature|
	vec3 f = vec3( cdrf_eval_profile( cdrfLut, n_dot_l, cdrfKappa.x ).r, cdrf_eval_profile( cdrfLut, n_dot_l, cdrfKappa.y ).g,
	               cdrf_eval_profile( cdrfLut, n_dot_l, cdrfKappa.z ).b );
#if defined( CDRF_TRANSMISSION )
	// the preview's ASSET_PROFILE_TRANSMISSION: f_table + T at this fragment's thickness
	f += cdrf_transmission( cdrfThicknessM, n_dot_l, cdrfTransmissionTau, cdrfTransmissionEll, cdrfTransmissionPower );
#endif
	return f;
#elif defined( CDRF_LUT )
	return cdrf_eval_rgb( cdrfLut, n_dot_l, cdrfSigma );
#else
	return vec3( cdrf_analytic( n_dot_l, cdrfSigma.x ), cdrf_analytic( n_dot_l, cdrfSigma.y ),
	             cdrf_analytic( n_dot_l, cdrfSigma.z ) );
#endif
}`;

const SIGMA_FRAGMENT = /* glsl */`
	{
		vec3 cdrfByScale = cdrf_png_curvature( texture2D( cdrfCurvature, vCdrfUv ), cdrfDecodeScale, cdrfDecodeOffset );
		cdrfKappa = abs( cdrf_channel_curvature( cdrfByScale, cdrfChannelScale ) );
		cdrfSigma = cdrf_sigma( cdrfSigma0, cdrfKappa );
#if defined( CDRF_TRANSMISSION )
		cdrfThicknessM = cdrfThicknessScale * texture2D( cdrfThickness, vCdrfUv ).g;
#endif
	}`;

// with CDRF_TRANSMISSION (a material model's transmission term and the asset's thickness map): what
// cdrf_transmission reads, the thickness in metres at this fragment (set before the lights) and the term's values
const TRANSMISSION_PARS = /* glsl */`
uniform sampler2D cdrfThickness;     // G: thickness (m) x cdrfThicknessScale (1 for a decoded texture)
uniform float cdrfThicknessScale;
uniform vec3 cdrfTransmissionTau;    // extras.cdrf.profile.transmission: tau (fraction of the albedo), ell_m, power
uniform vec3 cdrfTransmissionEll;
uniform vec3 cdrfTransmissionPower;
float cdrfThicknessM;`;

// n.l unclamped in, f per channel out: the CDRF replaces max(n.l, 0) of the diffuse term only
const DIFFUSE_CDRF = /* glsl */`reflectedLight.directDiffuse += cdrfDiffuse( dot( geometryNormal, directLight.direction ) ) * directLight.color * diffuseBRDF * ( 1.0 - F );`;

// The light probe's irradiance through the CDRF: sum_lm A_l(sigma) L_lm Y_lm(n) per channel (the snippet's
// cdrf_ambient_sh, fitted A_l), n the shading normal in world space (as three's getLightProbeIrradiance),
// sigma the direct term's; at sigma = 0 it is three's shGetIrradianceAt (whose constants are A_l(0) Y_lm).
// With CDRF_AMBIENT_PROFILE (a material model that is a sum of Gaussians) the model's own ambient instead, as the
// preview's ENV_PROFILE: cdrf_ambient_sh_profile at each channel's |curvature| (its Gaussians' cdrf_ambient_sh,
// weighted, times its albedo factor).  Lambert (cdrfOn 0): three's own.
const PROBE_PARS = /* glsl */`
#if defined( USE_LIGHT_PROBES )
vec3 cdrfProbeIrradiance( const in vec3 probe[ 9 ], const in vec3 normal ) {
	if ( cdrfOn < 0.5 ) return getLightProbeIrradiance( probe, normal );
#if defined( CDRF_AMBIENT_PROFILE )
	return cdrf_ambient_sh_profile( probe, transformNormalByInverseViewMatrix( normal, viewMatrix ), cdrfKappa );
#else
	return cdrf_ambient_sh( probe, transformNormalByInverseViewMatrix( normal, viewMatrix ), cdrfSigma );
#endif
}
#endif`;

const PROBE_CDRF = 'irradiance += cdrfProbeIrradiance( lightProbe, geometryNormal );';

/** [{material, index}] of the meshes' materials with extras.cdrf (index: the glTF material). */
function cdrfMaterials(gltf) {
  const seen = new Map();
  gltf.scene.traverse((o) => {
    if (!o.isMesh) return;
    for (const m of Array.isArray(o.material) ? o.material : [o.material]) {
      if (m && m.userData && m.userData.cdrf && !seen.has(m)) {
        const assoc = gltf.parser.associations.get(m);
        seen.set(m, { material: m, index: assoc && assoc.materials !== undefined ? assoc.materials : null });
      }
    }
  });
  return [...seen.values()];
}

/** The curvature texture's slot: { name, texture (glTF index), texCoord, transform (Matrix3) }. */
export function curvatureSlot(json, materialIndex, params) {
  const defs = json.materials || [];
  const def = defs[materialIndex] || defs.find((m) => m.extras && m.extras.cdrf) || {};
  const ext = def.extensions || {};
  const diffuse = ext.KHR_materials_diffuse_transmission && ext.KHR_materials_diffuse_transmission.diffuseTransmissionTexture;
  // with a thickness map (params.thickness) the volume slot is the thickness's and the curvature is
  // also behind the transmission slot, which Blender keeps (asset-schema.md#thickness-map)
  const transmission = ext.KHR_materials_transmission && ext.KHR_materials_transmission.transmissionTexture;
  const volume = !params.thickness && ext.KHR_materials_volume && ext.KHR_materials_volume.thicknessTexture;
  let info, name;
  if (diffuse) { info = diffuse; name = 'diffuseTransmissionTexture'; }
  else if (transmission) { info = transmission; name = 'transmissionTexture'; }
  else if (volume) { info = volume; name = 'thicknessTexture'; }
  else if (Number.isInteger(params.curvature_texture)) { info = { index: params.curvature_texture }; name = 'extras'; }
  else throw new Error('the asset has no curvature texture (no PNG was embedded)');
  // Blender 5 writes thicknessTexture without its texCoord: the parameters' own then (asset-schema.md)
  let texCoord = info.texCoord !== undefined ? info.texCoord : 0;
  if (name !== 'diffuseTransmissionTexture' && info.texCoord === undefined) texCoord = params.curvature_texcoord || 0;
  const tt = info.extensions && info.extensions.KHR_texture_transform;
  const transform = new Matrix3();
  if (tt) {
    if (tt.texCoord !== undefined) texCoord = tt.texCoord;
    const [ox, oy] = tt.offset || [0, 0], [sx, sy] = tt.scale || [1, 1], r = tt.rotation || 0;
    const c = Math.cos(r), s = Math.sin(r);
    // KHR_texture_transform: T * R * S, R = [[c, s], [-s, c]] (row-major)
    transform.set(c * sx, s * sy, ox, -s * sx, c * sy, oy, 0, 0, 1);
  }
  if (texCoord > 3) throw new Error(`curvature texCoord ${texCoord} is beyond TEXCOORD_3`);
  return { name, texture: info.index, texCoord, transform };
}

/** { texture, kind, scale, offset }: the curvature as a float texture in 1/m, or three's 8-bit one. */
async function curvatureTexture(parser, json, slot, params, renderer) {
  const bytes = await imageBytes(parser, json, slot.texture);
  const png = bytes ? await decodePng(bytes).catch(() => null) : null;
  // png_decode[c] = [scale, offset] per PNG channel; 0 for a channel the list lacks (fewer scales)
  const pd = params.png_decode || [];
  const [scale, offset] = [0, 1].map((k) => [0, 1, 2].map((c) => (pd[c] ? pd[c][k] : 0)));
  if (!png || png.depth !== 16 || png.channels !== 4) {
    // not our 16-bit PNG any more: three's decoded image, 8 bits per channel
    const texture = await parser.getDependency('texture', slot.texture);
    texture.colorSpace = NoColorSpace;
    return { texture, kind: '8-bit (the image is not the 16-bit PNG)', scale, offset };
  }
  const n = png.width * png.height;
  const values = new Float32Array(4 * n);
  const s = scale.map((x) => x / 65535);
  for (let i = 0; i < n; i++) {
    for (let c = 0; c < 3; c++) values[4 * i + c] = offset[c] + s[c] * png.data[4 * i + c];
    values[4 * i + 3] = png.data[4 * i + 3] / 65535;
  }
  const float = floatLinear(renderer);
  const texture = float
    ? new DataTexture(values, png.width, png.height, RGBAFormat, FloatType)
    : new DataTexture(halves(values), png.width, png.height, RGBAFormat, HalfFloatType);
  // row 0 is the image's first scanline = glTF v = 0: uploaded as is (flipY false), sampled at the glTF UV
  texture.flipY = false;
  asData(texture);
  return { texture, kind: float ? '16-bit PNG as 32-bit float' : '16-bit PNG as half float',
           scale: [1, 1, 1], offset: [0, 0, 0] };
}

const NO_THICKNESS = 'the material model has a transmission term but the asset has no thickness map (bake with '
  + '--outputs ...,thickness): the table alone is shaded';

/** The thickness map of a material model's transmission term (extras.cdrf.profile.transmission), read as the
 * preview reads it from the GLB (cdrf_bake.io.gltf_read.embedded_thickness): the image behind
 * KHR_materials_volume.thicknessTexture when extras.cdrf.thickness flags that slot as the thickness's, G x
 * thickness.factor_m metres.  { texture, owned, scale (texel G -> metres), info }: texture null without the
 * term (info null) or without the map (info.note says the table is shaded alone, once on the console). */
async function thicknessMap(parser, json, materialIndex, params, renderer) {
  const term = params.profile && params.profile.transmission;
  if (!term) return { texture: null, info: null };
  for (const k of ['tau', 'ell_m', 'power']) {
    if (!Array.isArray(term[k]) || term[k].length !== 3 || !term[k].every(Number.isFinite)) {
      throw new Error(`extras.cdrf.profile.transmission.${k} is not 3 numbers`);
    }
  }
  const defs = json.materials || [];
  const def = defs[materialIndex] || defs.find((m) => m.extras && m.extras.cdrf) || {};
  const volume = (def.extensions || {}).KHR_materials_volume;
  const slot = volume && volume.thicknessTexture;
  if (!params.thickness || typeof params.thickness !== 'object' || !slot || typeof slot !== 'object') {
    console.warn(`cdrf.js: ${NO_THICKNESS}`);
    return { texture: null, info: { shaded: false, note: NO_THICKNESS } };
  }
  const factor = params.thickness.factor_m;
  if (!(Number.isFinite(factor) && factor >= 0)) throw new Error(`extras.cdrf.thickness.factor_m is ${factor}, not metres >= 0`);
  const info = { shaded: true, note: 'the direct light shades f_table + T(thickness, n.l)' };
  const bytes = await imageBytes(parser, json, slot.index);
  const png = bytes ? await decodePng(bytes).catch(() => null) : null;
  if (!png) {  // not a PNG this decodes any more (a tool re-encoded it): three's texture, G at 8 bits
    const texture = await parser.getDependency('texture', slot.index);
    texture.colorSpace = NoColorSpace;
    return { texture, owned: false, scale: factor, info: { ...info, thickness: '8-bit (three\'s own decode)' } };
  }
  // decode_image's G: grey (1, 2 channels) or G, over the sample maximum, times factor_m
  const n = png.width * png.height, c = png.channels, g = c >= 3 ? 1 : 0;
  const s = factor / (png.depth === 16 ? 65535 : 255);
  const values = new Float32Array(4 * n);
  for (let i = 0; i < n; i++) {
    const d = s * png.data[c * i + g];
    values[4 * i] = values[4 * i + 1] = values[4 * i + 2] = d;
    values[4 * i + 3] = 1;
  }
  const float = floatLinear(renderer);
  const texture = float
    ? new DataTexture(values, png.width, png.height, RGBAFormat, FloatType)
    : new DataTexture(halves(values), png.width, png.height, RGBAFormat, HalfFloatType);
  texture.flipY = false;  // row 0 = glTF v = 0, as the curvature's
  asData(texture);
  const kind = `${png.depth}-bit PNG as ${float ? '32-bit float' : 'half float'}`;
  return { texture, owned: true, scale: 1, info: { ...info, thickness: kind } };
}

/** The uniforms of CDRF_TRANSMISSION: the thickness map and the term's tau, ell_m, power (per channel). */
function transmissionUniforms(term, thickness) {
  return {
    cdrfThickness: { value: thickness.texture },
    cdrfThicknessScale: { value: thickness.scale },
    cdrfTransmissionTau: { value: new Vector3(...term.tau) },
    cdrfTransmissionEll: { value: new Vector3(...term.ell_m) },
    cdrfTransmissionPower: { value: new Vector3(...term.power) },
  };
}

function exrName(params, parser) {
  const name = params.textures && params.textures.curvature_exr;
  if (!name) throw new Error('the asset names no curvature EXR (extras.cdrf.textures.curvature_exr)');
  return resolve(name, parser).href;
}

/** The curvature EXR (R, G, B = H at scales 0, 1, 2 in 1/m, A coverage), rows put back in file order. */
async function curvatureExr(url, renderer) {
  const float = floatLinear(renderer);
  const [texture, header] = await loadExr(url, float ? FloatType : HalfFloatType);
  if (header['cdrf:units'] !== '1/m') throw new Error(`${url} is not a cdrf-bake curvature EXR (cdrf:units)`);
  flipRows(texture);
  asData(texture);
  return { texture, kind: `EXR as ${float ? '32-bit float' : 'half float'}`, scale: [1, 1, 1], offset: [0, 0, 0] };
}

/** 32-bit float textures where the GPU filters them linearly (without a renderer to ask: assumed). */
function floatLinear(renderer) {
  return !renderer || renderer.extensions.has('OES_texture_float_linear');
}

/** A data texture as the CDRF reads it: bilinear, clamp to edge, no mipmaps, no colour transform. */
function asData(texture) {
  texture.magFilter = texture.minFilter = LinearFilter;
  texture.generateMipmaps = false;
  texture.wrapS = texture.wrapT = ClampToEdgeWrapping;
  texture.colorSpace = NoColorSpace;
  texture.needsUpdate = true;
  return texture;
}

function halves(values) {
  const out = new Uint16Array(values.length);
  for (let i = 0; i < values.length; i++) out[i] = DataUtils.toHalfFloat(values[i]);
  return out;
}

/** The raw bytes of glTF texture `index`'s image (bufferView or URI), or null. */
async function imageBytes(parser, json, index) {
  const tex = (json.textures || [])[index];
  if (!tex || tex.source === undefined) return null;
  const image = json.images[tex.source];
  if (image.bufferView !== undefined) return new Uint8Array(await parser.getDependency('bufferView', image.bufferView));
  if (image.uri) {
    const url = resolve(image.uri, parser);
    const r = await fetch(url);
    return r.ok ? new Uint8Array(await r.arrayBuffer()) : null;
  }
  return null;
}

/** A URI of the asset (relative to the glTF file, as GLTFLoader resolves it) as a URL. */
function resolve(uri, parser) {
  const page = typeof document !== 'undefined' ? document.baseURI : undefined;
  return new URL(uri, new URL(parser.options.path || './', page));
}

/** { texture, kind, owned, meta }: the generic LUT (or a material model's table, v_axis "curvature", when the
 * asset's extras.cdrf.profile says it is one), or { texture: null } for the analytic shader.
 * A LUT loaded by URL brings its own range (its EXR header's cdrf:v_max, cdrf:v_axis, cdrf:domain:
 * a batch's shared table or a project table serves any asset); a DataTexture given uses
 * extras.cdrf.lut's, unless its userData.cdrf holds { v_axis, v_max, domain }. */
async function loadLut(options, params, parser) {
  let meta = params.lut || {};
  let source = options.lut;
  if (source === undefined) {
    const name = params.textures && params.textures.lut;
    source = name ? resolve(name, parser).href : null;
  }
  if (source === null) return { texture: null, kind: 'analytic', meta };
  let texture = source, owned = false;
  if (typeof source === 'string') {
    let header;
    try {
      [texture, header] = await loadExr(source);
      owned = true;
    } catch (e) {
      if (options.lut !== undefined) throw e;  // asked for by name: its failure is the caller's to see
      return { texture: null, kind: 'analytic (no LUT beside the asset)', meta };
    }
    if (!(header['cdrf:v_max'] > 0)) throw new Error(`${source} is not a cdrf-bake LUT (no cdrf:v_max in its header)`);
    meta = { v_axis: header['cdrf:v_axis'], v_max: header['cdrf:v_max'], domain: header['cdrf:domain'] };
    flipRows(texture);
  } else if (texture.userData && texture.userData.cdrf) {
    meta = texture.userData.cdrf;
  }
  const profile = meta.v_axis === 'curvature' && params.profile;  // a material model's table (channels R, G, B)
  if (meta.v_axis !== 'sigma' && !profile) {
    if (owned) texture.dispose();
    return { texture: null, kind: 'analytic (the LUT is a material table, not the generic one)', meta: params.lut || {} };
  }
  asData(texture);
  const what = profile ? `material table (${params.profile.name}) ` : 'LUT ';
  return { texture, kind: `${what}${texture.image.width}x${texture.image.height}`, owned, meta };
}

/** [texture, header]: three's EXRLoader, keeping the header it parses (loadAsync drops it). */
function loadExr(url, type = HalfFloatType) {
  return new Promise((done, fail) => new EXRLoader().setDataType(type)
    .load(url, (t, data) => done([t, data.header || {}]), undefined, fail));
}

/** EXRLoader returns an EXR's rows bottom-up: put row 0 (the file's first scanline) first again. */
function flipRows(texture) {
  const { data, height } = texture.image;
  const row = data.length / height;
  const tmp = data.slice(0, row);
  for (let top = 0, bottom = height - 1; top < bottom; top++, bottom--) {
    tmp.set(data.subarray(top * row, (top + 1) * row));
    data.copyWithin(top * row, bottom * row, (bottom + 1) * row);
    data.set(tmp, bottom * row);
  }
}

function sharedUniforms(params, slot, curvature, lut) {
  const meta = lut.meta;
  const size = lut.texture ? [lut.texture.image.width, lut.texture.image.height] : [meta.width || 2, meta.height || 2];
  return {
    cdrfCurvature: { value: curvature.texture },
    cdrfDecodeScale: { value: new Vector3(...curvature.scale) },
    cdrfDecodeOffset: { value: new Vector3(...curvature.offset) },
    cdrfChannelScale: { value: new Vector3(...params.channel_scale) },
    cdrfSigma0: { value: new Vector3(...params.sigma0_m) },
    cdrfOn: { value: 1 },
    cdrfUvTransform: { value: slot.transform },
    cdrfLut: { value: lut.texture },
    CDRF_SIGMA_MAX: { value: meta.v_max || 1 },
    CDRF_LUT_W: { value: size[0] },
    CDRF_LUT_H: { value: size[1] },
    CDRF_KAPPA_MAX: { value: meta.v_axis === 'curvature' ? meta.v_max : 1 },
    CDRF_PROFILE_W: { value: meta.v_axis === 'curvature' ? size[0] : 2 },
    CDRF_PROFILE_H: { value: meta.v_axis === 'curvature' ? size[1] : 2 },
  };
}
