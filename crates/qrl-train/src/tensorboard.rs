//! TensorBoard event files, written directly: TFRecord framing (length, masked CRC-32C, data,
//! masked CRC-32C) around hand-encoded `Event` protobufs of scalar summaries, one record per
//! call, flushed at once, so a killed run loses no logged scalar.

use anyhow::{Context, Result};
use std::fs::File;
use std::io::Write;
use std::path::Path;

/// CRC-32C (Castagnoli), as TFRecord framing needs it.
fn crc32c(data: &[u8]) -> u32 {
    let mut crc = !0u32;
    for &byte in data {
        crc ^= byte as u32;
        for _ in 0..8 {
            crc = if crc & 1 != 0 { (crc >> 1) ^ 0x82F6_3B78 } else { crc >> 1 };
        }
    }
    !crc
}

fn masked_crc(data: &[u8]) -> u32 {
    let crc = crc32c(data);
    (crc.rotate_right(15)).wrapping_add(0xA282_EAD8)
}

fn varint(mut v: u64, out: &mut Vec<u8>) {
    while v >= 0x80 {
        out.push((v as u8) | 0x80);
        v >>= 7;
    }
    out.push(v as u8);
}

/// Protobuf field with a length-delimited payload.
fn bytes_field(field: u64, payload: &[u8], out: &mut Vec<u8>) {
    varint(field << 3 | 2, out);
    varint(payload.len() as u64, out);
    out.extend_from_slice(payload);
}

/// An `Event` protobuf: wall_time (1, double), step (2, int64), then one of its payloads.
fn event(wall_time: f64, step: u64, payload: impl FnOnce(&mut Vec<u8>)) -> Vec<u8> {
    let mut e = Vec::new();
    varint(1 << 3 | 1, &mut e);
    e.extend_from_slice(&wall_time.to_le_bytes());
    varint(2 << 3, &mut e);
    varint(step, &mut e);
    payload(&mut e);
    e
}

/// A TensorBoard event file of scalar summaries.
pub struct Events {
    file: File,
}

impl Events {
    /// Starts a new event file in `dir`. `resumed_at` marks a restart: TensorBoard then drops
    /// the earlier file's points after that step, so the curve continues without a doubled stretch.
    pub fn create(dir: &Path, resumed_at: Option<u64>) -> Result<Self> {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        let now = wall_time();
        let path = dir.join(format!("events.out.tfevents.{}.qrl-train.{}", now as u64, std::process::id()));
        let file = File::create(&path).with_context(|| format!("creating {}", path.display()))?;
        let mut events = Self { file };
        events.write(&event(now, 0, |e| bytes_field(3, b"brain.Event:2", e)))?;
        if let Some(step) = resumed_at {
            // SessionLog { status: START } (Event field 6).
            events.write(&event(now, step, |e| bytes_field(6, &[1 << 3, 1], e)))?;
        }
        Ok(events)
    }

    fn write(&mut self, data: &[u8]) -> Result<()> {
        let len = (data.len() as u64).to_le_bytes();
        let mut record = Vec::with_capacity(data.len() + 16);
        record.extend_from_slice(&len);
        record.extend_from_slice(&masked_crc(&len).to_le_bytes());
        record.extend_from_slice(data);
        record.extend_from_slice(&masked_crc(data).to_le_bytes());
        self.file.write_all(&record).context("writing TensorBoard events")?;
        self.file.flush()?;
        Ok(())
    }

    /// Scalars `tag = value` at `step`.
    pub fn scalars(&mut self, step: u64, values: &[(&str, f64)]) -> Result<()> {
        let data = event(wall_time(), step, |e| {
            let mut summary = Vec::new();
            for (tag, value) in values {
                let mut v = Vec::new();
                bytes_field(1, tag.as_bytes(), &mut v);
                varint(2 << 3 | 5, &mut v);
                v.extend_from_slice(&(*value as f32).to_le_bytes());
                bytes_field(1, &v, &mut summary);
            }
            bytes_field(5, &summary, e);
        });
        self.write(&data)
    }
}

fn wall_time() -> f64 {
    std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map(|d| d.as_secs_f64()).unwrap_or(0.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn crc32c_of_the_standard_check_string() {
        assert_eq!(crc32c(b"123456789"), 0xE306_9283);
    }

    #[test]
    fn varints_are_protobuf_varints() {
        let mut out = Vec::new();
        varint(300, &mut out);
        assert_eq!(out, [0xAC, 0x02]);
    }

    #[test]
    fn event_records_are_framed_with_lengths_and_checksums() {
        let dir = tempfile::tempdir().unwrap();
        let mut events = Events::create(dir.path(), Some(5)).unwrap();
        events.scalars(7, &[("loss", 0.5)]).unwrap();
        let path = std::fs::read_dir(dir.path()).unwrap().next().unwrap().unwrap().path();
        let bytes = std::fs::read(path).unwrap();
        let mut at = 0;
        let mut records = 0;
        while at < bytes.len() {
            let len = u64::from_le_bytes(bytes[at..at + 8].try_into().unwrap()) as usize;
            assert_eq!(u32::from_le_bytes(bytes[at + 8..at + 12].try_into().unwrap()), masked_crc(&bytes[at..at + 8]));
            let data = &bytes[at + 12..at + 12 + len];
            assert_eq!(u32::from_le_bytes(bytes[at + 12 + len..at + 16 + len].try_into().unwrap()), masked_crc(data));
            at += 16 + len;
            records += 1;
        }
        assert_eq!(records, 3, "file version, session start, one summary");
        assert!(bytes.windows(4).any(|w| w == b"loss"));
    }
}
