// Reading a record's Parquet artifact in the browser (dataset runs: zstd-compressed, one row per 1 ms sample).
// hyparquet (pure JS) with fzstd as its ZSTD decompressor; both vendored under /vendor.
import { parquetReadObjects } from "/vendor/hyparquet/src/read.js";
import { decompress } from "/vendor/fzstd/fzstd.js";

const compressors = {
  ZSTD: (input, outputLength) => decompress(input, new Uint8Array(outputLength)),
};

/** {column: number[]} of the Parquet file at `url`, every `stride`-th row kept so at most `maxRows` remain. */
export async function parquetColumns(url, { maxRows = 6000 } = {}) {
  const res = await fetch(url, { credentials: "same-origin" });
  if (!res.ok) throw new Error(`HTTP ${res.status} for ${url}`);
  const file = await res.arrayBuffer();
  const rows = await parquetReadObjects({ file, compressors });
  const stride = Math.max(1, Math.ceil(rows.length / maxRows));
  const cols = {};
  for (let i = 0; i < rows.length; i += stride) {
    for (const [k, v] of Object.entries(rows[i])) (cols[k] ||= []).push(v == null ? null : Number(v));
  }
  return { cols, rows: rows.length, stride };
}
