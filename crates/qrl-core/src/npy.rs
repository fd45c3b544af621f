//! The NumPy `.npy` format (version 1 and 2, C order), for reference data and for exporting
//! arrays to Python: `u8`, `bool`, `i32` and `f32` arrays, little-endian.

#[derive(Debug, Clone, PartialEq)]
pub struct Array {
    /// NumPy's dtype string, e.g. `|u1`, `<f4`.
    pub dtype: String,
    pub shape: Vec<usize>,
    /// The raw little-endian element bytes.
    pub data: Vec<u8>,
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum NpyError {
    #[error("not an .npy file (bad magic)")]
    Magic,
    #[error("truncated .npy file")]
    Truncated,
    #[error("unsupported .npy header: {0}")]
    Header(String),
}

impl Array {
    pub fn parse(bytes: &[u8]) -> Result<Self, NpyError> {
        if bytes.len() < 10 || &bytes[..6] != b"\x93NUMPY" {
            return Err(NpyError::Magic);
        }
        let (header_len, start) = match bytes[6] {
            1 => (u16::from_le_bytes([bytes[8], bytes[9]]) as usize, 10),
            2 | 3 if bytes.len() >= 12 => (u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]) as usize, 12),
            v => return Err(NpyError::Header(format!("version {v}"))),
        };
        let header = bytes.get(start..start + header_len).ok_or(NpyError::Truncated)?;
        let header = std::str::from_utf8(header).map_err(|_| NpyError::Header("not text".into()))?;
        let field = |key: &str| -> Result<&str, NpyError> {
            let at = header.find(&format!("'{key}':")).ok_or_else(|| NpyError::Header(format!("no {key}")))?;
            Ok(header[at + key.len() + 3..].trim_start())
        };
        if !field("fortran_order")?.starts_with("False") {
            return Err(NpyError::Header("Fortran order".into()));
        }
        let descr = field("descr")?;
        let dtype = descr.trim_start_matches('\'').split('\'').next().unwrap_or_default().to_string();
        let shape_text = field("shape")?;
        let inner = shape_text.trim_start_matches('(').split(')').next().unwrap_or_default();
        let shape = inner
            .split(',')
            .map(str::trim)
            .filter(|s| !s.is_empty())
            .map(|s| s.parse().map_err(|_| NpyError::Header(format!("shape {inner}"))))
            .collect::<Result<Vec<usize>, _>>()?;
        let item = match dtype.as_str() {
            "|u1" | "|b1" | "<u1" => 1,
            "<i4" | "<f4" | "<u4" => 4,
            other => return Err(NpyError::Header(format!("dtype {other}"))),
        };
        let len = shape.iter().product::<usize>() * item;
        let data = bytes.get(start + header_len..start + header_len + len).ok_or(NpyError::Truncated)?.to_vec();
        Ok(Self { dtype, shape, data })
    }

    pub fn as_f32(&self) -> Vec<f32> {
        self.data.chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect()
    }
    pub fn as_i32(&self) -> Vec<i32> {
        self.data.chunks_exact(4).map(|c| i32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect()
    }
}
