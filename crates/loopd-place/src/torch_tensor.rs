//! Reads a bare `torch.save(tensor)` file (such as AnyLoc's published `c_centers.pt`) without
//! interpreting its pickle.
//!
//! burn's PyTorch reader needs a dictionary at the root; a bare tensor is refused. A modern
//! `torch.save` file is an uncompressed ZIP holding `<name>/data.pkl` (the pickle) and one
//! entry `<name>/data/<key>` per storage with the raw little-endian bytes. For a single
//! contiguous tensor there is exactly one storage entry; its element type is named in the
//! pickle as the global `torch.FloatStorage` / `HalfStorage` / `DoubleStorage` /
//! `BFloat16Storage`. The pickle is not executed: its opcodes are only walked to read the
//! integers that follow the storage reference (`BINPERSID`), which are the storage offset
//! and the size tuple of `torch._utils._rebuild_tensor_v2`. A non-zero offset or a size that
//! does not fill the storage (a view of a larger tensor) is refused.

use std::path::Path;

use crate::error::{PlaceError, Result};

struct Entry {
    name: String,
    method: u16,
    size: usize,
    local_offset: usize,
}

fn u16_at(b: &[u8], o: usize) -> Option<u16> {
    Some(u16::from_le_bytes(b.get(o..o + 2)?.try_into().ok()?))
}

fn u32_at(b: &[u8], o: usize) -> Option<u32> {
    Some(u32::from_le_bytes(b.get(o..o + 4)?.try_into().ok()?))
}

fn central_directory(b: &[u8]) -> Option<Vec<Entry>> {
    // End of central directory record: signature 0x06054b50, searched backwards.
    let eocd = (0..b.len().saturating_sub(21))
        .rev()
        .find(|&i| u32_at(b, i) == Some(0x0605_4b50))?;
    let count = u16_at(b, eocd + 10)? as usize;
    let mut off = u32_at(b, eocd + 16)? as usize;
    let mut entries = Vec::with_capacity(count);
    for _ in 0..count {
        if u32_at(b, off)? != 0x0201_4b50 {
            return None;
        }
        let method = u16_at(b, off + 10)?;
        let size = u32_at(b, off + 24)? as usize;
        let n = u16_at(b, off + 28)? as usize;
        let m = u16_at(b, off + 30)? as usize;
        let k = u16_at(b, off + 32)? as usize;
        let local_offset = u32_at(b, off + 42)? as usize;
        let name = String::from_utf8_lossy(b.get(off + 46..off + 46 + n)?).into_owned();
        entries.push(Entry {
            name,
            method,
            size,
            local_offset,
        });
        off += 46 + n + m + k;
    }
    Some(entries)
}

fn entry_data<'a>(b: &'a [u8], e: &Entry) -> Option<&'a [u8]> {
    let o = e.local_offset;
    if u32_at(b, o)? != 0x0403_4b50 {
        return None;
    }
    let n = u16_at(b, o + 26)? as usize;
    let m = u16_at(b, o + 28)? as usize;
    b.get(o + 30 + n + m..o + 30 + n + m + e.size)
}

/// Walks pickle opcodes (without executing them) and returns the storage offset and the size
/// tuple that follow the first `BINPERSID`.
fn offset_and_size(p: &[u8]) -> Option<(usize, Vec<usize>)> {
    let mut i = 0;
    let mut after_persid: Option<Vec<i64>> = None;
    while i < p.len() {
        let op = p[i];
        i += 1;
        let mut int = None;
        match op {
            0x80 => i += 1, // PROTO
            0x95 => i += 8, // FRAME
            b'c' => {
                // GLOBAL module\nname\n
                for _ in 0..2 {
                    i += p.get(i..)?.iter().position(|&b| b == b'\n')? + 1;
                }
            }
            b'X' | b'B' => i += 4 + u32_at(p, i)? as usize, // BINUNICODE, BINBYTES
            0x8c | b'U' | b'C' => i += 1 + *p.get(i)? as usize, // SHORT_BINUNICODE, SHORT_BINSTRING, SHORT_BINBYTES
            b'K' => {
                int = Some(i64::from(*p.get(i)?));
                i += 1;
            }
            b'M' => {
                int = Some(i64::from(u16_at(p, i)?));
                i += 2;
            }
            b'J' => {
                int = Some(i64::from(i32::from_le_bytes(
                    p.get(i..i + 4)?.try_into().ok()?,
                )));
                i += 4;
            }
            0x8a => {
                // LONG1: n bytes little-endian two's complement
                let n = *p.get(i)? as usize;
                let bytes = p.get(i + 1..i + 1 + n)?;
                let mut v: i64 = 0;
                for (k, b) in bytes.iter().enumerate().take(8) {
                    v |= i64::from(*b) << (8 * k);
                }
                int = Some(v);
                i += 1 + n;
            }
            b'q' | b'h' => i += 1, // BINPUT, BINGET
            b'r' | b'j' => i += 4, // LONG_BINPUT, LONG_BINGET
            b'G' => i += 8,        // BINFLOAT
            b'Q' => {
                if after_persid.is_none() {
                    after_persid = Some(Vec::new());
                }
                continue;
            }
            0x85..=0x87 | b't' => {
                // TUPLE1..3 / TUPLE: closes the size tuple when we are collecting.
                if let Some(v) = &after_persid
                    && !v.is_empty()
                {
                    let offset = usize::try_from(v[0]).ok()?;
                    let size = v[1..]
                        .iter()
                        .map(|&x| usize::try_from(x).ok())
                        .collect::<Option<Vec<_>>>()?;
                    return Some((offset, size));
                }
            }
            b'(' | b')' | b'N' | b'R' | b'}' | b']' | b's' | b'u' | b'a' | b'e' | b'b' | 0x88
            | 0x89 | 0x94 => {}
            b'.' => return None,
            _ => return None,
        }
        if let (Some(v), Some(x)) = (after_persid.as_mut(), int) {
            v.push(x);
        }
    }
    None
}

/// Reads a bare saved float tensor. `shape` may contain one `0`, inferred from the size.
/// The shape recorded in the pickle must agree. Returns the shape and the values as `f32`.
pub fn read_bare_tensor(path: &Path, shape: &[usize]) -> Result<(Vec<usize>, Vec<f32>)> {
    let bytes = std::fs::read(path).map_err(|e| PlaceError::io(path, e))?;
    let bad = |m: &str| PlaceError::bad_file(path, m.to_string());
    let entries = central_directory(&bytes).ok_or_else(|| {
        bad("not a torch.save ZIP file (legacy pickle-only files are not supported)")
    })?;
    let pkl = entries
        .iter()
        .find(|e| e.name.ends_with("/data.pkl") || e.name == "data.pkl")
        .ok_or_else(|| bad("no data.pkl in the archive"))?;
    let storages: Vec<&Entry> = entries
        .iter()
        .filter(|e| {
            let parts: Vec<&str> = e.name.rsplitn(3, '/').collect();
            parts.len() >= 2 && parts[1] == "data"
        })
        .collect();
    if storages.len() != 1 {
        return Err(bad(&format!(
            "expected one tensor storage, found {} (a dictionary checkpoint? use the .pth loader)",
            storages.len()
        )));
    }
    let st = storages[0];
    if st.method != 0 || pkl.method != 0 {
        return Err(bad(
            "compressed ZIP entries are not supported (torch.save does not write them)",
        ));
    }
    let pickle = entry_data(&bytes, pkl).ok_or_else(|| bad("truncated data.pkl"))?;
    let has = |s: &str| pickle.windows(s.len()).any(|w| w == s.as_bytes());
    let width = if has("FloatStorage") {
        4
    } else if has("DoubleStorage") {
        8
    } else if has("HalfStorage") || has("BFloat16Storage") {
        2
    } else {
        return Err(bad(
            "the saved tensor is not a float / double / half / bfloat16 tensor",
        ));
    };
    let bf16 = has("BFloat16Storage");
    let data = entry_data(&bytes, st).ok_or_else(|| bad("truncated tensor storage"))?;
    let numel = data.len() / width;
    let known: usize = shape.iter().filter(|&&s| s != 0).product();
    let mut resolved = shape.to_vec();
    if let Some(free) = resolved.iter_mut().find(|s| **s == 0) {
        if known == 0 || !numel.is_multiple_of(known) {
            return Err(bad(&format!(
                "storage of {numel} elements is not a multiple of {known}"
            )));
        }
        *free = numel / known;
    }
    if resolved.iter().product::<usize>() != numel {
        return Err(bad(&format!(
            "storage holds {numel} elements, shape {shape:?} needs {known}"
        )));
    }
    let (offset, saved) = offset_and_size(pickle)
        .ok_or_else(|| bad("could not read the tensor size from data.pkl"))?;
    if offset != 0 || saved != resolved {
        return Err(bad(&format!(
            "saved tensor has size {saved:?} (storage offset {offset}), expected {resolved:?}"
        )));
    }
    let values = data
        .chunks_exact(width)
        .map(|c| match (width, bf16) {
            (4, _) => f32::from_le_bytes([c[0], c[1], c[2], c[3]]),
            (8, _) => f64::from_le_bytes(c.try_into().unwrap_or([0; 8])) as f32,
            (_, true) => half::bf16::from_le_bytes([c[0], c[1]]).to_f32(),
            _ => half::f16::from_le_bytes([c[0], c[1]]).to_f32(),
        })
        .collect();
    Ok((resolved, values))
}
