// PNG decoding at the file's own bit depth, for the 16-bit curvature PNG of a cdrf-bake asset.
//
// Browsers decode every PNG to 8 bits per channel (an <img>, createImageBitmap, three's
// TextureLoader), which turns a 16-bit curvature texture into steps of 1/255 of its range.  This
// decoder keeps the samples: it inflates IDAT with the platform's DecompressionStream (browsers,
// Node 18+) and undoes the five scanline filters.  Non-interlaced greyscale, grey+alpha, RGB and RGBA
// at 8 or 16 bits (what cdrf-bake and the tools after it write); anything else throws.
//
// decodePng(bytes) -> { width, height, channels, depth, data }: data is a Uint16Array (depth 16) or
// Uint8Array (depth 8) of width * height * channels samples, row 0 = the image's first scanline.

const SIGNATURE = [137, 80, 78, 71, 13, 10, 26, 10];
const CHANNELS = { 0: 1, 2: 3, 4: 2, 6: 4 };

export async function decodePng(bytes) {
  const u8 = bytes instanceof Uint8Array ? bytes : new Uint8Array(bytes);
  if (!SIGNATURE.every((b, i) => u8[i] === b)) throw new Error('not a PNG file');
  const view = new DataView(u8.buffer, u8.byteOffset, u8.byteLength);
  let header = null;
  const idat = [];
  for (let at = 8; at + 8 <= u8.length;) {
    const length = view.getUint32(at);
    const type = String.fromCharCode(...u8.subarray(at + 4, at + 8));
    const body = u8.subarray(at + 8, at + 8 + length);
    if (type === 'IHDR') {
      header = { width: view.getUint32(at + 8), height: view.getUint32(at + 12), depth: body[8],
                 colorType: body[9], interlace: body[12] };
    } else if (type === 'IDAT') {
      idat.push(body);
    } else if (type === 'IEND') {
      break;
    }
    at += 12 + length;
  }
  if (!header || !idat.length) throw new Error('PNG without IHDR or IDAT');
  const channels = CHANNELS[header.colorType];
  if (!channels || (header.depth !== 8 && header.depth !== 16) || header.interlace !== 0) {
    throw new Error(`unsupported PNG: colour type ${header.colorType}, ${header.depth} bits, interlace ${header.interlace}`);
  }
  const raw = await inflate(idat);
  const bpp = channels * header.depth / 8;  // bytes per pixel, the filters' left distance
  const stride = header.width * bpp;
  if (raw.length < header.height * (stride + 1)) throw new Error('PNG data is truncated');
  const pixels = unfilter(raw, header.height, stride, bpp);
  const n = header.width * header.height * channels;
  let data;
  if (header.depth === 16) {
    data = new Uint16Array(n);
    for (let i = 0; i < n; i++) data[i] = (pixels[2 * i] << 8) | pixels[2 * i + 1];  // big-endian samples
  } else {
    data = pixels.subarray(0, n);
  }
  return { width: header.width, height: header.height, channels, depth: header.depth, data };
}

async function inflate(chunks) {
  const stream = new Blob(chunks).stream().pipeThrough(new DecompressionStream('deflate'));
  return new Uint8Array(await new Response(stream).arrayBuffer());
}

function unfilter(raw, height, stride, bpp) {
  // one loop per filter type: a switch per byte costs ~5x on a 2048^2 texture
  const out = new Uint8Array(height * stride);
  const zero = new Uint8Array(stride);
  for (let y = 0; y < height; y++) {
    const filter = raw[y * (stride + 1)];
    const src = raw.subarray(y * (stride + 1) + 1, (y + 1) * (stride + 1));
    const row = out.subarray(y * stride, (y + 1) * stride);
    const up = y > 0 ? out.subarray((y - 1) * stride, y * stride) : zero;
    switch (filter) {
      case 0: row.set(src); break;
      case 1:
        for (let x = 0; x < stride; x++) row[x] = (src[x] + (x >= bpp ? row[x - bpp] : 0)) & 255;
        break;
      case 2:
        for (let x = 0; x < stride; x++) row[x] = (src[x] + up[x]) & 255;
        break;
      case 3:
        for (let x = 0; x < stride; x++) row[x] = (src[x] + (((x >= bpp ? row[x - bpp] : 0) + up[x]) >> 1)) & 255;
        break;
      case 4:
        for (let x = 0; x < stride; x++) {
          const a = x >= bpp ? row[x - bpp] : 0, c = x >= bpp ? up[x - bpp] : 0;
          row[x] = (src[x] + paeth(a, up[x], c)) & 255;
        }
        break;
      default: throw new Error(`bad PNG filter ${filter} on row ${y}`);
    }
  }
  return out;
}

function paeth(a, b, c) {
  const p = a + b - c;
  const pa = Math.abs(p - a), pb = Math.abs(p - b), pc = Math.abs(p - c);
  return pa <= pb && pa <= pc ? a : pb <= pc ? b : c;
}
