// Atari ROMs for live play. The project never ships or fetches one from the web: the user gives the
// page a file (picker or drop), the wasm module checks its md5 against the ones ALE knows, and the
// page keeps it in IndexedDB for the next visit. A local page (scripts/play) also finds the local
// `ale` crate's copies in roms/.
import { identifyRom } from "../pkg/qrl_wasm.js";

const DB = "qrl-playground";
const STORE = "roms";

function openDb() {
  return new Promise((resolve, reject) => {
    const request = indexedDB.open(DB, 1);
    request.onupgradeneeded = () => request.result.createObjectStore(STORE);
    request.onsuccess = () => resolve(request.result);
    request.onerror = () => reject(request.error);
  });
}

async function transact(mode, act) {
  const db = await openDb();
  try {
    return await new Promise((resolve, reject) => {
      const request = act(db.transaction(STORE, mode).objectStore(STORE));
      request.onsuccess = () => resolve(request.result);
      request.onerror = () => reject(request.error);
    });
  } finally {
    db.close();
  }
}

// A ROM file's bytes: the game it is (throws, naming the md5, for any other file), kept for next time.
export async function acceptRom(bytes) {
  const game = identifyRom(bytes);
  try {
    await transact("readwrite", (store) => store.put(bytes, game));
  } catch {
    // Private windows may refuse storage: the ROM still plays for this visit.
  }
  return game;
}

// The ROM of `game`: the one kept in the browser, else the local page's copy, else null.
export async function findRom(game) {
  try {
    const kept = await transact("readonly", (store) => store.get(game));
    if (kept && identifyRom(kept) === game) return kept;
  } catch {
    // no storage: fall through to the local copy
  }
  try {
    const response = await fetch(`roms/${game}.bin`);
    if (!response.ok) return null;
    const bytes = new Uint8Array(await response.arrayBuffer());
    return identifyRom(bytes) === game ? bytes : null;
  } catch {
    return null;
  }
}

export const isRomFile = (name) => /\.(bin|a26)$/i.test(name);
