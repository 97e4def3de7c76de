//! OIP v2 tensors: raw contents are little-endian, row-major; BYTES elements are a 4-byte
//! little-endian length followed by the bytes. Inputs may also come as typed `contents`.

use ati_proto::inference::{InferTensorContents, ModelInferResponse};

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TensorError {
    #[error("tensor `{name}`: {reason}")]
    Bad { name: String, reason: String },
    #[error("no output `{0}`")]
    Missing(String),
}

fn bad(name: &str, reason: impl Into<String>) -> TensorError {
    TensorError::Bad { name: name.into(), reason: reason.into() }
}

/// Elements of `shape` (all dims must be ≥ 0).
pub fn elements(name: &str, shape: &[i64]) -> Result<usize, TensorError> {
    shape.iter().try_fold(1usize, |n, &d| {
        let d = usize::try_from(d).map_err(|_| bad(name, format!("negative dim in {shape:?}")))?;
        n.checked_mul(d).ok_or_else(|| bad(name, format!("shape {shape:?} overflows")))
    })
}

pub fn encode_bytes(items: &[&[u8]]) -> Vec<u8> {
    let mut out = Vec::new();
    for it in items {
        out.extend_from_slice(&(it.len() as u32).to_le_bytes());
        out.extend_from_slice(it);
    }
    out
}

pub fn decode_bytes(name: &str, raw: &[u8], n: usize) -> Result<Vec<Vec<u8>>, TensorError> {
    // Every element takes at least its 4-byte length: reserve from the bytes there are, never from
    // the count a peer claims (fuzz/oip_tensor found a shape of 2^40 aborting the allocation).
    let mut out = Vec::with_capacity(n.min(raw.len() / 4));
    let mut i = 0;
    while i < raw.len() {
        let len_bytes: [u8; 4] =
            raw.get(i..i + 4).and_then(|b| b.try_into().ok()).ok_or_else(|| bad(name, "truncated BYTES length"))?;
        let len = u32::from_le_bytes(len_bytes) as usize;
        let item = raw.get(i + 4..i + 4 + len).ok_or_else(|| bad(name, "truncated BYTES element"))?;
        out.push(item.to_vec());
        i += 4 + len;
    }
    if out.len() != n {
        return Err(bad(name, format!("{} BYTES elements, shape says {n}", out.len())));
    }
    Ok(out)
}

pub fn f32_raw(v: &[f32]) -> Vec<u8> {
    v.iter().flat_map(|x| x.to_le_bytes()).collect()
}

pub fn i64_raw(v: &[i64]) -> Vec<u8> {
    v.iter().flat_map(|x| x.to_le_bytes()).collect()
}

fn chunks<const N: usize>(name: &str, raw: &[u8], n: usize) -> Result<Vec<[u8; N]>, TensorError> {
    if n.checked_mul(N) != Some(raw.len()) {
        return Err(bad(name, format!("{} bytes, expected {n} × {N}", raw.len())));
    }
    Ok(raw.chunks_exact(N).map(|c| c.try_into().unwrap_or([0; N])).collect())
}

/// An output tensor of a response, from raw contents when present, else typed contents.
pub struct Output<'a> {
    pub name: &'a str,
    pub datatype: &'a str,
    pub shape: &'a [i64],
    raw: Option<&'a [u8]>,
    contents: Option<&'a InferTensorContents>,
}

pub fn output<'a>(r: &'a ModelInferResponse, name: &str) -> Result<Output<'a>, TensorError> {
    let (i, o) =
        r.outputs.iter().enumerate().find(|(_, o)| o.name == name).ok_or_else(|| TensorError::Missing(name.into()))?;
    Ok(Output {
        name: &o.name,
        datatype: &o.datatype,
        shape: &o.shape,
        raw: r.raw_output_contents.get(i).map(Vec::as_slice),
        contents: o.contents.as_ref(),
    })
}

impl Output<'_> {
    pub fn len(&self) -> Result<usize, TensorError> {
        elements(self.name, self.shape)
    }

    pub fn is_empty(&self) -> bool {
        self.len().is_ok_and(|n| n == 0)
    }

    pub fn f32s(&self) -> Result<Vec<f32>, TensorError> {
        let n = self.len()?;
        match (self.datatype, self.raw, self.contents) {
            ("FP32", Some(raw), _) => Ok(chunks::<4>(self.name, raw, n)?.into_iter().map(f32::from_le_bytes).collect()),
            ("FP32", None, Some(c)) if c.fp32_contents.len() == n => Ok(c.fp32_contents.clone()),
            ("FP64", Some(raw), _) => {
                Ok(chunks::<8>(self.name, raw, n)?.into_iter().map(|b| f64::from_le_bytes(b) as f32).collect())
            }
            ("FP64", None, Some(c)) if c.fp64_contents.len() == n => {
                Ok(c.fp64_contents.iter().map(|v| *v as f32).collect())
            }
            (dt, ..) => Err(bad(self.name, format!("expected FP32 or FP64 with {n} values, got {dt}"))),
        }
    }

    pub fn i64s(&self) -> Result<Vec<i64>, TensorError> {
        let n = self.len()?;
        match (self.datatype, self.raw, self.contents) {
            ("INT64", Some(raw), _) => {
                Ok(chunks::<8>(self.name, raw, n)?.into_iter().map(i64::from_le_bytes).collect())
            }
            ("INT64", None, Some(c)) if c.int64_contents.len() == n => Ok(c.int64_contents.clone()),
            ("INT32", Some(raw), _) => {
                Ok(chunks::<4>(self.name, raw, n)?.into_iter().map(|b| i64::from(i32::from_le_bytes(b))).collect())
            }
            ("INT32", None, Some(c)) if c.int_contents.len() == n => {
                Ok(c.int_contents.iter().map(|v| i64::from(*v)).collect())
            }
            (dt, ..) => Err(bad(self.name, format!("expected INT64 or INT32 with {n} values, got {dt}"))),
        }
    }

    pub fn strings(&self) -> Result<Vec<String>, TensorError> {
        let n = self.len()?;
        let items = match (self.datatype, self.raw, self.contents) {
            ("BYTES", Some(raw), _) => decode_bytes(self.name, raw, n)?,
            ("BYTES", None, Some(c)) if c.bytes_contents.len() == n => c.bytes_contents.clone(),
            (dt, ..) => return Err(bad(self.name, format!("expected BYTES with {n} values, got {dt}"))),
        };
        items.into_iter().map(|b| String::from_utf8(b).map_err(|_| bad(self.name, "not UTF-8"))).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bytes_round_trip_and_truncation_is_an_error() {
        let raw = encode_bytes(&[b"orange", b"", b"fox squirrel"]);
        assert_eq!(decode_bytes("l", &raw, 3).unwrap(), vec![b"orange".to_vec(), vec![], b"fox squirrel".to_vec()]);
        assert!(decode_bytes("l", &raw[..raw.len() - 1], 3).is_err());
        assert!(decode_bytes("l", &raw, 2).is_err());
        assert!(elements("x", &[2, -1]).is_err());
        assert_eq!(elements("x", &[2, 3, 4]).unwrap(), 24);
    }

    /// Found by `fuzz/oip_tensor`: a shape that claims 2^40 BYTES elements made the decoder
    /// reserve them before reading any, and an element count times the width could overflow.
    #[test]
    fn a_claimed_shape_never_sizes_an_allocation() {
        let raw = encode_bytes(&[b"x"]);
        let e = decode_bytes("label", &raw, 1 << 40).unwrap_err();
        assert_eq!(e.to_string(), "tensor `label`: 1 BYTES elements, shape says 1099511627776");
        let e = chunks::<8>("p", &[0; 16], usize::MAX / 4).unwrap_err();
        assert!(e.to_string().contains("16 bytes"), "{e}");
    }
}
