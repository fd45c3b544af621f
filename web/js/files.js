// Reading the files the page works on: the bundled assets, and a user's own checkpoint or recording.

export const MAX_FILE_BYTES = 64 * 1024 * 1024;
export const MAX_UNPACKED_BYTES = 256 * 1024 * 1024;
export const mib = (bytes) => `${Math.ceil(bytes / 2 ** 20)} MiB`;

// Unpacks gzip (recordings ship compressed) while counting, so that a small file that unpacks to
// gigabytes is refused before it takes the tab's memory.
export async function gunzipIfNeeded(bytes, name) {
  if (bytes[0] !== 0x1f || bytes[1] !== 0x8b) return bytes;
  const reader = new Blob([bytes]).stream().pipeThrough(new DecompressionStream("gzip")).getReader();
  const chunks = [];
  let length = 0;
  for (;;) {
    let chunk;
    try {
      chunk = await reader.read();
    } catch {
      throw new Error(`${name} looks gzip-compressed but does not decompress (truncated?)`);
    }
    if (chunk.done) break;
    length += chunk.value.length;
    if (length > MAX_UNPACKED_BYTES) {
      reader.cancel();
      throw new Error(
        `${name} unpacks to more than ${mib(MAX_UNPACKED_BYTES)}; the page takes files up to ${mib(MAX_UNPACKED_BYTES)} unpacked`,
      );
    }
    chunks.push(chunk.value);
  }
  const unpacked = new Uint8Array(length);
  let at = 0;
  for (const chunk of chunks) {
    unpacked.set(chunk, at);
    at += chunk.length;
  }
  return unpacked;
}

export async function fetchBytes(url) {
  const response = await fetch(url);
  if (!response.ok) throw new Error(`${url}: HTTP ${response.status}`);
  return new Uint8Array(await response.arrayBuffer());
}

// A safetensors file begins with its header's length (8 bytes) and then the header, a JSON object.
const looksLikeSafetensors = (bytes) => bytes.length > 8 && bytes[8] === 0x7b;
const isRecording = (bytes) => new TextDecoder().decode(bytes.slice(0, 8)) === "QRLREC01";

// Sorts dropped or chosen files into a checkpoint and a recording, each `{name, bytes}` or
// undefined; throws, naming the file, for one that is too large or neither.
export async function readUserFiles(files) {
  const found = {};
  for (const file of files) {
    if (file.size > MAX_FILE_BYTES) throw new Error(`${file.name} is ${mib(file.size)}; the page takes files up to ${mib(MAX_FILE_BYTES)}`);
    const bytes = await gunzipIfNeeded(new Uint8Array(await file.arrayBuffer()), file.name);
    if (isRecording(bytes)) found.recording = { name: file.name, bytes };
    else if (looksLikeSafetensors(bytes)) found.checkpoint = { name: file.name, bytes };
    else throw new Error(`${file.name} is neither a checkpoint (.safetensors) nor a recording (.qrlrec)`);
  }
  return found;
}

// Runs a loader, naming the file in what it throws.
export function loadNamed(name, load) {
  try {
    return load();
  } catch (err) {
    throw new Error(`${name}: ${err.message ?? err}`);
  }
}
