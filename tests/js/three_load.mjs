#!/usr/bin/env node
// Load each FILE (.glb / .gltf) with three.js GLTFLoader in plain Node and print one JSON document:
//   {"three": REVISION, "files": [{"file", "ok", "scenes", "sceneNodes": [names...],
//     "nodes": [names in traversal order], "skinnedMeshes": [{name, bones, boneNames, vertexCount}],
//     "meshes": n, "textures": [{slot, name, mime, width, height, byteLength}],
//     "animations": [{name, duration, tracks, trackNames}], "errors": [...], "warnings": [...]}]}
// Images are not decoded (no DOM): createImageBitmap is stubbed to check each image's bytes are
// reachable and are a PNG / JPEG / WebP, reporting its header size.
// Exit status: 0 if every file loaded without errors, 1 otherwise, 2 on bad usage.
import { readFile } from 'node:fs/promises';
import path from 'node:path';
import { pathToFileURL } from 'node:url';
import { resolveObjectURL } from 'node:buffer';

// Minimal globals some three.js code paths touch; no DOM is provided (untextured assets need none).
globalThis.self ??= globalThis;
globalThis.window ??= globalThis;
// FileLoader (external .bin of a .gltf) reports progress with ProgressEvent, absent from Node
globalThis.ProgressEvent ??= class ProgressEvent extends Event {
  constructor(type, init = {}) {
    super(type);
    this.lengthComputable = !!init.lengthComputable;
    this.loaded = init.loaded ?? 0;
    this.total = init.total ?? 0;
  }
};

// Images: no DOM, so decode nothing, but check the bytes are reachable and are a PNG / JPEG / WebP
// with a size: GLTFLoader then uses ImageBitmapLoader (fetch + createImageBitmap) for textures.
function imageSize(b) {
  const u32 = (o) => ((b[o] << 24) | (b[o + 1] << 16) | (b[o + 2] << 8) | b[o + 3]) >>> 0;
  if (b.length >= 24 && b[0] === 0x89 && b[1] === 0x50 && b[2] === 0x4e && b[3] === 0x47) {
    return { mime: 'image/png', width: u32(16), height: u32(20) };
  }
  if (b.length >= 4 && b[0] === 0xff && b[1] === 0xd8) {
    let o = 2;
    while (o + 9 < b.length && b[o] === 0xff) {
      const marker = b[o + 1];
      const len = (b[o + 2] << 8) | b[o + 3];
      if (marker >= 0xc0 && marker <= 0xcf && ![0xc4, 0xc8, 0xcc].includes(marker)) {
        return { mime: 'image/jpeg', width: (b[o + 7] << 8) | b[o + 8], height: (b[o + 5] << 8) | b[o + 6] };
      }
      o += 2 + len;
    }
    return { mime: 'image/jpeg', width: 0, height: 0 };
  }
  if (b.length >= 12 && String.fromCharCode(...b.slice(0, 4)) === 'RIFF' && String.fromCharCode(...b.slice(8, 12)) === 'WEBP') {
    return { mime: 'image/webp', width: 0, height: 0 };
  }
  return null;
}
globalThis.createImageBitmap ??= async (blob) => {
  const bytes = new Uint8Array(await blob.arrayBuffer());
  const info = imageSize(bytes);
  if (!info) throw new Error(`not a PNG, JPEG or WebP image (${bytes.length} bytes)`);
  return { ...info, byteLength: bytes.length, close() {} };
};

const THREE = await import('three');
const { GLTFLoader } = await import('three/examples/jsm/loaders/GLTFLoader.js');

// external .bin / image URIs of a .gltf: FileLoader uses fetch(), which in Node has no file: support
const realFetch = globalThis.fetch;
globalThis.fetch = async (input, init) => {
  const url = typeof input === 'string' ? input : input.url;
  if (url.startsWith('blob:')) {
    const blob = resolveObjectURL(url);
    return blob ? new Response(blob, { status: 200 }) : new Response(null, { status: 404 });
  }
  if (url.startsWith('file:')) {
    try {
      const data = await readFile(new URL(url));
      return new Response(data, { status: 200 });
    } catch (e) {
      return new Response(null, { status: 404, statusText: String(e.code || e.message) });
    }
  }
  return realFetch(input, init);
};

function parse(loader, buffer, resourcePath) {
  return new Promise((resolve, reject) => loader.parse(buffer, resourcePath, resolve, reject));
}

async function loadFile(file) {
  const abs = path.resolve(file);
  const result = { file, ok: false, errors: [], warnings: [] };
  const origWarn = console.warn;
  const origError = console.error;
  // three.js reports non-fatal problems through console.warn / console.error: collect them
  console.warn = (...a) => result.warnings.push(a.map(String).join(' '));
  console.error = (...a) => result.errors.push(a.map(String).join(' '));
  try {
    const bytes = await readFile(abs);
    const buffer = bytes.buffer.slice(bytes.byteOffset, bytes.byteOffset + bytes.byteLength);
    const resourcePath = pathToFileURL(path.dirname(abs)).href + '/';
    const loader = new GLTFLoader();
    const gltf = await parse(loader, buffer, resourcePath);
    const scene = gltf.scene;
    result.scenes = gltf.scenes.length;
    result.sceneNodes = scene.children.map((o) => o.name);
    result.nodes = [];
    result.skinnedMeshes = [];
    result.meshes = 0;
    // unnamed nodes get random UUIDs as track targets: report them as '#<traversal index>'
    const stable = new Map();
    let counter = 0;
    scene.traverse((o) => {
      if (o !== scene) stable.set(o.uuid, `#${counter++}`);
    });
    const textures = new Map();
    scene.traverse((o) => {
      if (o !== scene) result.nodes.push(o.name);
      if (o.isMesh) result.meshes += 1;
      if (o.isMesh) {
        for (const m of Array.isArray(o.material) ? o.material : [o.material]) {
          for (const [slot, t] of Object.entries(m || {})) {
            if (t && t.isTexture && !textures.has(t.uuid)) {
              const img = t.image || {};
              textures.set(t.uuid, { slot, name: t.name, mime: img.mime ?? null, width: img.width ?? null,
                                     height: img.height ?? null, byteLength: img.byteLength ?? null });
            }
          }
        }
      }
      if (o.isSkinnedMesh) {
        result.skinnedMeshes.push({
          name: o.name,
          bones: o.skeleton.bones.length,
          boneNames: o.skeleton.bones.map((b) => b.name),
          vertexCount: o.geometry.attributes.position ? o.geometry.attributes.position.count : 0,
        });
      }
    });
    result.textures = [...textures.values()];
    result.animations = gltf.animations.map((clip) => ({
      name: clip.name,
      duration: clip.duration,
      tracks: clip.tracks.length,
      trackNames: clip.tracks.map((t) => {
        const dot = t.name.lastIndexOf('.');
        const target = t.name.slice(0, dot);
        return (stable.get(target) ?? target) + t.name.slice(dot);
      }),
    }));
    result.ok = result.errors.length === 0;
  } catch (e) {
    result.errors.push(String(e && e.message ? e.message : e));
  } finally {
    console.warn = origWarn;
    console.error = origError;
  }
  return result;
}

const files = process.argv.slice(2);
if (!files.length) {
  process.stderr.write('usage: node three_load.mjs FILE...\n');
  process.exit(2);
}
const out = [];
for (const f of files) out.push(await loadFile(f));
process.stdout.write(JSON.stringify({ three: THREE.REVISION, files: out }, null, 2) + '\n');
process.exitCode = out.every((r) => r.ok) ? 0 : 1;
