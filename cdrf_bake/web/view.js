// The page of `cdrf-bake view` (cdrf_bake/render/view.py serves it with /config.json).
// Interactive: orbit controls, CDRF/Lambert toggle, a movable light, live sigma0 sliders per
// channel, the ambient light (a THREE.LightProbe: the environment's L2 SH with --env, else a dim
// white-over-grey hemisphere; cdrf.js shades it through the CDRF) and the flags that reproduce the
// view (--sigma0, --light-dir, --view-dir, --env).
// Screenshot mode: one frame with the camera and light of `cdrf-bake preview` (and the environment's
// probe at intensity 1 with --env), posted to the server.
import * as THREE from 'three';
import { GLTFLoader } from 'three/addons/loaders/GLTFLoader.js';
import { OrbitControls } from 'three/addons/controls/OrbitControls.js';
import { applyCdrf, patchMaterial } from '/web/cdrf.js';

const config = await (await fetch('/config.json')).json();
const shot = config.mode === 'screenshot';
const report = (path, body) => fetch(path, { method: 'POST', body });
let fixedDir = null;  // the light's world direction while it does not follow the camera
if (shot) {
  document.body.classList.add('screenshot');
  addEventListener('error', (e) => report('/error', String(e.message || e)));
  addEventListener('unhandledrejection', (e) => report('/error', String(e.reason && (e.reason.stack || e.reason))));
}

try {
  await main();
} catch (e) {
  document.getElementById('status').textContent = String(e);
  if (shot) await report('/error', String(e && (e.stack || e)));
  else throw e;
}

async function main() {
  const renderer = new THREE.WebGLRenderer({ antialias: false, preserveDrawingBuffer: true, alpha: false });
  renderer.setPixelRatio(1);
  renderer.outputColorSpace = THREE.SRGBColorSpace;
  renderer.toneMapping = THREE.NoToneMapping;
  renderer.setClearColor(0x000000, 1);
  renderer.debug.onShaderError = (gl, program, vs, fs) => {
    const log = gl.getShaderInfoLog(fs) || gl.getShaderInfoLog(vs) || gl.getProgramInfoLog(program);
    throw new Error(`shader compile error: ${log}`);
  };
  const [w, h] = shot ? config.size : [innerWidth, innerHeight];
  renderer.setSize(w, h, false);
  document.body.appendChild(renderer.domElement);

  const gltf = await new GLTFLoader().loadAsync(config.asset);
  const cdrf = await applyCdrf(gltf, { lut: config.lut, curvature: config.curvature, renderer });
  const scene = new THREE.Scene();
  scene.add(gltf.scene);
  const originals = new Map();
  gltf.scene.traverse((o) => { if (o.isMesh) originals.set(o, o.material); });
  const looks = previewLook(originals, cdrf);
  const light = new THREE.DirectionalLight(0xffffff, Math.PI);  // three's Lambert is albedo / pi: a unit light
  scene.add(light);
  const probe = ambientProbe(config.env);
  scene.add(probe);

  const panels = shot && config.layout === 'figure1' ? ['lambert', 'cdrf'] : ['cdrf'];
  const camera = makeCamera(config.camera, w / panels.length / h);
  if (shot) {
    looks.apply(true);
    light.position.fromArray(config.light_dir);
    light.intensity = config.direct_light ? Math.PI : 0;
    probe.intensity = config.env ? 1 : 0;
    if (config.env && config.env.show_background) {
      const background = await envBackground(config.env);
      background.update(camera, w / panels.length / h, 1);
      scene.add(background.mesh);
    }
    drawPanels(renderer, scene, camera, cdrf, panels, w, h);
    await report('/info', JSON.stringify(cdrf.info));
    const blob = await new Promise((done) => renderer.domElement.toBlob(done, 'image/png'));
    await report('/screenshot', blob);
    return;
  }
  await interactive(renderer, scene, camera, cdrf, looks, light, probe);
}

// The ambient light as a LightProbe (radiance SH, three's SphericalHarmonics3 order): the environment's
// L2 coefficients (config.env.sh, from cdrf_bake.model.sh.project_equirect), or without one the SH of a
// hemisphere light, white sky over 0x444444 ground: irradiance mix(ground, sky, (1 + n.y) / 2) is bands
// 0 and 1 exactly, L_00 = (sky + ground) / 2 / (pi Y_00), L_1-1 = (sky - ground) / 2 / (2 pi / 3 Y_1).
function ambientProbe(env) {
  const sh = new THREE.SphericalHarmonics3();
  if (env) {
    sh.fromArray(env.sh.flat());
  } else {
    const sky = new THREE.Color(0xffffff), ground = new THREE.Color(0x444444);  // linear, as HemisphereLight's
    const y00 = 0.282095, y1 = 0.488603;
    sh.coefficients[0].set(sky.r + ground.r, sky.g + ground.g, sky.b + ground.b).multiplyScalar(0.5 / (Math.PI * y00));
    sh.coefficients[1].set(sky.r - ground.r, sky.g - ground.g, sky.b - ground.b).multiplyScalar(0.5 / (2 * Math.PI / 3 * y1));
  }
  return new THREE.LightProbe(sh, 0);
}

// The environment as the background, as the preview draws it: the map itself (not its SH) along each
// pixel's camera ray, bilinear from /env.bin (RGBA float32 rows bottom-up: three's equirectUv, u = 0.5
// along the map's +X, towards +Z; v = 1 up), times the intensity; an orthographic camera's rays through a
// 30 degree perspective.  A full-screen triangle drawn first, no depth; { mesh, update(camera, aspect, scale) }.
async function envBackground(env) {
  const [w, h] = env.background_size;
  const data = new Float32Array(await (await fetch(env.background)).arrayBuffer());
  const texture = new THREE.DataTexture(data, w, h, THREE.RGBAFormat, THREE.FloatType);
  texture.colorSpace = THREE.NoColorSpace;
  texture.magFilter = texture.minFilter = THREE.LinearFilter;
  texture.wrapS = THREE.RepeatWrapping;
  texture.wrapT = THREE.ClampToEdgeWrapping;
  texture.generateMipmaps = false;
  texture.needsUpdate = true;
  const uniforms = {
    envMap: { value: texture }, envScale: { value: env.intensity },
    mapFromWorld: { value: new THREE.Matrix3().set(...env.map_from_world.flat()) },
    rayRight: { value: new THREE.Vector3() }, rayUp: { value: new THREE.Vector3() }, rayForward: { value: new THREE.Vector3() },
  };
  const material = new THREE.ShaderMaterial({
    uniforms, depthTest: false, depthWrite: false,
    vertexShader: /* glsl */`
      varying vec2 vNdc;
      void main() { vNdc = position.xy; gl_Position = vec4( position.xy, 0.0, 1.0 ); }`,
    fragmentShader: /* glsl */`
      #include <common>
      uniform sampler2D envMap;
      uniform float envScale;
      uniform mat3 mapFromWorld;
      uniform vec3 rayRight, rayUp, rayForward;   // tangents folded in: d = forward + x right + y up
      varying vec2 vNdc;
      void main() {
        vec3 d = normalize( mapFromWorld * normalize( rayForward + vNdc.x * rayRight + vNdc.y * rayUp ) );
        vec2 uv = vec2( atan( d.z, d.x ) * RECIPROCAL_PI2 + 0.5, asin( clamp( d.y, - 1.0, 1.0 ) ) * RECIPROCAL_PI + 0.5 );
        gl_FragColor = vec4( envScale * texture2D( envMap, uv ).rgb, 1.0 );
        #include <colorspace_fragment>
      }`,
  });
  const geometry = new THREE.BufferGeometry();
  geometry.setAttribute('position', new THREE.Float32BufferAttribute([-1, -1, 0, 3, -1, 0, -1, 3, 0], 3));
  const mesh = new THREE.Mesh(geometry, material);
  mesh.frustumCulled = false;
  mesh.renderOrder = -1;
  const axes = [new THREE.Vector3(), new THREE.Vector3(), new THREE.Vector3()];
  return {
    mesh,
    update(camera, aspect, scale) {  // aspect: the panel's width / height
      let tx, ty;
      if (camera.isPerspectiveCamera) {
        ty = Math.tan(THREE.MathUtils.degToRad(camera.fov) / 2);
        tx = ty * aspect;
      } else {
        const t = Math.tan(THREE.MathUtils.degToRad(30) / 2);
        [tx, ty] = aspect >= 1 ? [t * aspect, t] : [t, t / aspect];
      }
      camera.matrixWorld.extractBasis(...axes);
      uniforms.rayRight.value.copy(axes[0]).multiplyScalar(tx);
      uniforms.rayUp.value.copy(axes[1]).multiplyScalar(ty);
      uniforms.rayForward.value.copy(axes[2]).negate();
      uniforms.envScale.value = env.intensity * scale;
    },
  };
}

function makeCamera(c, aspect) {
  let camera;
  if (c.ortho) {
    const [hx, hy] = c.half_extent;
    camera = new THREE.OrthographicCamera(-hx, hx, hy, -hy, c.near, c.far);
  } else {
    camera = new THREE.PerspectiveCamera(c.fov_deg, aspect, c.near, c.far);
  }
  camera.position.fromArray(c.eye);
  camera.up.fromArray(c.up);
  camera.lookAt(new THREE.Vector3().fromArray(c.target));
  camera.updateMatrixWorld();
  return camera;
}

function drawPanels(renderer, scene, camera, cdrf, panels, w, h) {
  const pw = w / panels.length;
  renderer.setScissorTest(true);
  panels.forEach((p, i) => {
    cdrf.setEnabled(p === 'cdrf');
    renderer.setViewport(i * pw, 0, pw, h);
    renderer.setScissor(i * pw, 0, pw, h);
    renderer.render(scene, camera);
  });
  renderer.setScissorTest(false);
  cdrf.setEnabled(true);
}

// The preview's look: white, no specular, both sides shaded, the asset's own normal map (the preview
// shades with it); same CDRF uniforms as the asset's own.  One per original material: normalScale.y
// differs between meshes with and without TANGENT (GLTFLoader negates it for derivative tangents).
function previewLook(originals, cdrf) {
  const whites = new Map();
  const white = (m) => {
    if (!whites.has(m)) {
      const w = new THREE.MeshPhysicalMaterial({ color: 0xffffff, metalness: 0, roughness: 1, specularIntensity: 0,
                                                 side: THREE.DoubleSide });
      if (m.normalMap) {
        w.normalMap = m.normalMap;
        w.normalMapType = m.normalMapType;
        w.normalScale.copy(m.normalScale);
      }
      patchMaterial(w, cdrf.uniforms, cdrf.defines);
      whites.set(m, w);
    }
    return whites.get(m);
  };
  return {
    apply(on) { for (const [mesh, m] of originals) mesh.material = on ? white(m) : m; },
  };
}

async function interactive(renderer, scene, camera, cdrf, looks, light, probe) {
  const controls = new OrbitControls(camera, renderer.domElement);
  controls.target.fromArray(config.camera.target);
  controls.update();
  const $ = (id) => document.getElementById(id);
  const frame = new THREE.Matrix3().fromArray(config.to_asset_frame.flat()).transpose();  // three world -> asset
  const start = lightAngles(camera, config.light_dir);
  $('azimuth').value = start[0];
  $('elevation').value = start[1];
  const sigma = sliders($('sigmas'), cdrf);
  const env = config.env;
  $('ambient').value = env ? 1 : 0.1;
  $('direct').checked = config.direct_light;
  const background = env ? await envBackground(env) : null;
  $('background-row').hidden = !env;
  if (background) {
    $('background').checked = env.show_background;
    scene.add(background.mesh);
  }
  const draw = () => {
    // the environment at its own radiance x the slider; the hemisphere as three's HemisphereLight(pi x slider)
    probe.intensity = (env ? 1 : Math.PI) * +$('ambient').value;
    light.intensity = $('direct').checked ? Math.PI : 0;
    if (background) {
      background.mesh.visible = $('background').checked;
      background.update(camera, renderer.domElement.width / renderer.domElement.height, +$('ambient').value);
    }
    const dir = lightFrom(camera, +$('azimuth').value, +$('elevation').value, $('follow').checked, light);
    cdrf.setEnabled($('cdrf').checked);
    looks.apply($('look').checked);
    renderer.render(scene, camera);
    const asset = (v) => v.clone().applyMatrix3(frame).toArray().map((x) => x.toFixed(4)).join(',');
    const view = new THREE.Vector3();
    camera.getWorldDirection(view);
    $('flags').textContent = `--sigma0 ${sigma().map((s) => `${+(s * 1000).toPrecision(4)}mm`).join(',')}\n`
      + `${$('direct').checked ? `--light-dir=${asset(dir)} ` : ''}--view-dir=${asset(view)}${env ? ` --env ${env.name}` : ''}`;
  };
  // a material model's transmission term: shaded with the thickness map, else the table alone (cdrf.js's note)
  const trans = cdrf.info.transmission;
  const transText = !trans ? '' : trans.shaded ? '; transmission f + T' : '; transmission not shaded (no thickness map)';
  const ambientText = env && cdrf.info.ambient ? ' (ambient through the model\'s Gaussians)' : '';
  $('status').textContent = `${cdrf.info.curvature}; ${cdrf.info.lut}${transText}${env ? `; env ${env.name}` : ''}`
    + ambientText;
  if (trans) $('status').title = trans.note;
  $('copy').addEventListener('click', () => navigator.clipboard.writeText($('flags').textContent.replace('\n', ' ')));
  for (const id of ['cdrf', 'look', 'azimuth', 'elevation', 'follow', 'ambient', 'direct', 'background']) {
    $(id).addEventListener('input', draw);
  }
  $('sigmas').addEventListener('input', draw);
  controls.addEventListener('change', draw);
  addEventListener('resize', () => {
    renderer.setSize(innerWidth, innerHeight, false);
    if (camera.isPerspectiveCamera) { camera.aspect = innerWidth / innerHeight; camera.updateProjectionMatrix(); }
    draw();
  });
  draw();
}

// azimuth / elevation (degrees) of a world direction in the camera's frame (right, up, back)
function lightAngles(camera, dir) {
  const d = new THREE.Vector3().fromArray(dir).transformDirection(camera.matrixWorldInverse);
  return [THREE.MathUtils.radToDeg(Math.atan2(d.x, d.z)), THREE.MathUtils.radToDeg(Math.asin(THREE.MathUtils.clamp(d.y, -1, 1)))];
}

function lightFrom(camera, az, el, follow, light) {
  const a = THREE.MathUtils.degToRad(az), e = THREE.MathUtils.degToRad(el);
  const local = new THREE.Vector3(Math.sin(a) * Math.cos(e), Math.sin(e), Math.cos(a) * Math.cos(e));
  if (follow || !fixedDir) fixedDir = local.transformDirection(camera.matrixWorld);
  light.position.copy(fixedDir);
  return fixedDir.clone();
}

// one log-scale slider per channel, sigma0 / 20 ... sigma0 * 20; returns a getter of the values
function sliders(root, cdrf) {
  const base = cdrf.sigma0;
  const inputs = ['R', 'G', 'B'].map((c, i) => {
    const label = document.createElement('label');
    const input = Object.assign(document.createElement('input'), { type: 'range', min: -1, max: 1, step: 0.001, value: 0 });
    const out = document.createElement('span');
    label.append(`sigma0 ${c} `, input, ' ', out);
    root.append(label);
    const value = () => base[i] * 20 ** +input.value;
    input.addEventListener('input', () => {
      const s = cdrf.sigma0;
      s[i] = value();
      cdrf.setSigma0(s);
    });
    return { input, out, value };
  });
  return () => inputs.map((s) => { s.out.textContent = `${+(s.value() * 1000).toPrecision(4)} mm`; return s.value(); });
}
