// ambient_profile.js: the constants of a material model's ambient light, from its extras.cdrf.profile.
//
// A port of cdrf_bake.model.ambient_profile (mixture, const_block): a model that is a sum of Gaussians
// (Profile.to_dict(), kind "gaussians") reflects f = a(|kappa|) sum_k w_k f_cdrf(theta, sigma_k |kappa|) per
// channel, so its ambient is a(|kappa|) sum_k w_k E_cdrf(n, sigma_k |kappa|): the snippet's
// cdrf_ambient_sh_profile over the CDRF_PROFILE_* / CDRF_ALBEDO_* constants built here (the GLSL text of
// cdrf_bake.model.ambient_profile.const_block(model, "glsl"), character for character; tests compare them).
// Burley's model (kind "burley") takes its marginal's six-Gaussian form, CDRF_BURLEY_GAUSSIANS_PER_D at each
// channel's d (cdrf_bake.model.burley.GAUSSIANS_PER_D, BurleyProfile.gaussians); any other kind has none: null.
// Lengths in metres, curvatures in 1/m.  No three.js: node runs this module as the browser does.

import { CDRF_BURLEY_GAUSSIANS_PER_D } from './cdrf_snippet.js';

/**
 * The model's Gaussians slot by slot, as ambient_profile.mixture: slot k holds each channel's k-th Gaussian of
 * non-zero weight (K the most any channel has; a channel with fewer gets width 0 and weight 0 in the rest), and
 * the albedo factor's knots (1 at a single knot 0 without one).
 * Returns { sigmas: K x [r, g, b] metres, weights: K x [r, g, b], albedoKappa: n 1/m, albedo: n x [r, g, b] },
 * or null for a model that is not a sum of Gaussians.  Throws on a malformed Gaussian model.
 */
export function mixture(profile) {
  if (profile && typeof profile === 'object' && profile.kind === 'burley') {
    const d = numbers(profile.d_m, 'd_m', 3);
    if (d.some((x) => x < 0)) throw new Error('extras.cdrf.profile.d_m has a length < 0');
    return { sigmas: CDRF_BURLEY_GAUSSIANS_PER_D.map(([c]) => d.map((x) => c * x)),
             weights: CDRF_BURLEY_GAUSSIANS_PER_D.map(([, w]) => [w, w, w]), albedoKappa: [0], albedo: [[1, 1, 1]] };
  }
  if (!profile || typeof profile !== 'object' || (profile.kind ?? 'gaussians') !== 'gaussians') return null;
  const s = numbers(profile.sigmas_m, 'sigmas_m');
  const rows = profile.weights;
  if (!Array.isArray(rows) || rows.length !== 3) throw new Error('extras.cdrf.profile.weights is not 3 rows');
  const w = rows.map((r, c) => numbers(r, `weights[${c}]`, s.length));
  if (s.some((x) => x < 0)) throw new Error('extras.cdrf.profile.sigmas_m has a width < 0');
  const per = w.map((r) => r.flatMap((x, i) => (x !== 0 ? [i] : [])));
  const k = Math.max(1, ...per.map((idx) => idx.length));
  const sigmas = Array.from({ length: k }, () => [0, 0, 0]);
  const weights = Array.from({ length: k }, () => [0, 0, 0]);
  per.forEach((idx, c) => idx.forEach((i, slot) => { sigmas[slot][c] = s[i]; weights[slot][c] = w[c][i]; }));
  const knots = profile.albedo_kappa_per_m || [];
  if (!knots.length) return { sigmas, weights, albedoKappa: [0], albedo: [[1, 1, 1]] };
  const albedoKappa = numbers(knots, 'albedo_kappa_per_m');
  const a = profile.albedo;
  if (!Array.isArray(a) || a.length !== 3) throw new Error('extras.cdrf.profile.albedo is not 3 rows');
  const byChannel = a.map((r, c) => numbers(r, `albedo[${c}]`, albedoKappa.length));
  if (albedoKappa.some((x, i) => x < 0 || (i > 0 && x <= albedoKappa[i - 1])) || byChannel.flat().some((x) => x < 0)) {
    throw new Error('extras.cdrf.profile.albedo: factors >= 0 at ascending curvatures >= 0');
  }
  return { sigmas, weights, albedoKappa, albedo: albedoKappa.map((_, i) => byChannel.map((r) => r[i])) };
}

/** The GLSL constants of the model's ambient (ambient_profile.const_block(model, "glsl")), lines joined by
 * '\n', or null for a model that is not a sum of Gaussians. */
export function constBlock(profile) {
  const mix = mixture(profile);
  if (!mix) return null;
  const v3 = (row) => `vec3(${row.map(literal).join(', ')})`;
  const array = (name, type, items) => {
    const n = items.length;
    return `const ${type} ${name}[${n}] = ${type}[${n}](${items.join(', ')});`;
  };
  return [
    `const int CDRF_PROFILE_K = ${mix.sigmas.length};`,
    array('CDRF_PROFILE_SIGMAS_M', 'vec3', mix.sigmas.map(v3)),
    array('CDRF_PROFILE_WEIGHTS', 'vec3', mix.weights.map(v3)),
    `const int CDRF_ALBEDO_N = ${mix.albedoKappa.length};`,
    array('CDRF_ALBEDO_KAPPA', 'float', mix.albedoKappa.map(literal)),
    array('CDRF_ALBEDO', 'vec3', mix.albedo.map(v3)),
  ].join('\n');
}

/** A GLSL float literal exact to float32, as cdrf_bake.model.analytic.literal writes it: Python's
 * f"{x:.9g}" (9 significant digits, trailing zeros dropped, exponent form below 1e-4 and from 1e9), with ".0"
 * added when it has neither a point nor an exponent. */
export function literal(x) {
  const [mantissa, exp] = Math.abs(x).toExponential(8).split('e');
  const e = Number(exp);
  const digits = mantissa.replace('.', '');
  const sign = x < 0 || Object.is(x, -0) ? '-' : '';
  const trim = (int, frac) => (frac.replace(/0+$/, '') ? `${int}.${frac.replace(/0+$/, '')}` : int);
  let s;
  if (e < -4 || e >= 9) {
    s = `${trim(digits[0], digits.slice(1))}e${e < 0 ? '-' : '+'}${String(Math.abs(e)).padStart(2, '0')}`;
  } else if (e >= 0) {
    s = trim(digits.slice(0, e + 1), digits.slice(e + 1));
  } else {
    s = trim('0', '0'.repeat(-e - 1) + digits);
  }
  return /[.e]/.test(s) ? sign + s : `${sign + s}.0`;
}

function numbers(list, what, length) {
  if (!Array.isArray(list) || !list.length || !list.every(Number.isFinite)) {
    throw new Error(`extras.cdrf.profile.${what} is not a list of finite numbers`);
  }
  if (length !== undefined && list.length !== length) {
    throw new Error(`extras.cdrf.profile.${what} has ${list.length} values, not ${length}`);
  }
  return list;
}
