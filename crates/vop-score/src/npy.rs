//! numpy's `.npy` arrays as an `.npz` holds them: the header (format versions 1–3), fixed-width
//! string arrays and little-endian floats streamed a block at a time, each problem typed and
//! named by its array. Nothing of an array's data is read before its shape is known.

use std::io::Read;

/// Longest image name a `names` array may declare, in characters.
pub(crate) const MAX_NAME_CHARS: usize = 4_096;
/// Largest `.npy` header, bytes (numpy writes under 200).
pub(crate) const MAX_HEADER: usize = 1 << 20;

/// The header of one `.npy` array: its dtype and shape.
#[derive(Debug, PartialEq)]
pub(crate) struct NpyHeader {
    pub(crate) descr: String,
    pub(crate) shape: Vec<usize>,
}

/// What is wrong with one array of an embeddings file: the array's name and the problem, which
/// the caller reports as the file's one-line error.
#[derive(Debug, PartialEq, thiserror::Error)]
#[error("{array}: {problem}")]
pub(crate) struct NpyError {
    array: &'static str,
    problem: NpyProblem,
}

#[derive(Debug, PartialEq, thiserror::Error)]
pub(crate) enum NpyProblem {
    #[error("not an .npy array")]
    NotNpy,
    #[error("truncated header")]
    TruncatedHeader,
    #[error("unsupported .npy version {0}")]
    Version(u8),
    #[error("header of {0} bytes")]
    HugeHeader(usize),
    #[error("header is not text")]
    HeaderNotText,
    #[error("header has no dtype")]
    NoDtype,
    #[error("Fortran-ordered array; save it with np.ascontiguousarray")]
    FortranOrder,
    #[error("header has no shape")]
    NoShape,
    #[error("bad shape {0:?}")]
    BadShape(String),
    #[error("dtype {0}, expected float32 (<f4)")]
    NotFloat(String),
    #[error("the data is shorter than its shape ({0} values)")]
    Short(usize),
    #[error("more data than its shape holds")]
    Long,
    #[error("shape {0:?}, expected [N]")]
    NotVector(Vec<usize>),
    #[error(
        "dtype {0}; save names as fixed-width strings (np.array(names, dtype=str)), not objects"
    )]
    NotStrings(String),
    #[error("bad string dtype {0}")]
    BadStringDtype(String),
    #[error("names of {chars} characters (dtype {dtype})")]
    NameWidth { chars: usize, dtype: String },
    #[error("the data ends after {got} of {of} names")]
    NamesShort { got: usize, of: usize },
    #[error("invalid character")]
    BadChar,
    #[error("a name is not UTF-8")]
    NotUtf8,
    #[error(
        "{image} (patch {patch}, value {value}) is not finite or beyond ±65504, which f16 \
         storage cannot hold"
    )]
    PatchValue {
        image: String,
        patch: usize,
        value: f32,
    },
    #[error("{image} is not finite")]
    GlobalValue { image: String },
}

impl NpyProblem {
    pub(crate) fn of(self, array: &'static str) -> NpyError {
        NpyError {
            array,
            problem: self,
        }
    }
}

pub(crate) type NpyResult<T> = std::result::Result<T, NpyError>;

/// Reads the `.npy` preamble and header (format versions 1–3) from `r`, which is left at the
/// first data byte: nothing of the data is read before its shape is known.
pub(crate) fn read_npy_header(r: &mut impl Read, what: &'static str) -> NpyResult<NpyHeader> {
    use NpyProblem as P;
    let mut pre = [0u8; 8];
    r.read_exact(&mut pre).map_err(|_| P::NotNpy.of(what))?;
    if &pre[..6] != b"\x93NUMPY" {
        return Err(P::NotNpy.of(what));
    }
    let hlen = match pre[6] {
        1 => {
            let mut b = [0u8; 2];
            r.read_exact(&mut b)
                .map_err(|_| P::TruncatedHeader.of(what))?;
            usize::from(u16::from_le_bytes(b))
        }
        2 | 3 => {
            let mut b = [0u8; 4];
            r.read_exact(&mut b)
                .map_err(|_| P::TruncatedHeader.of(what))?;
            u32::from_le_bytes(b) as usize
        }
        v => return Err(P::Version(v).of(what)),
    };
    if hlen > MAX_HEADER {
        return Err(P::HugeHeader(hlen).of(what));
    }
    let mut raw = vec![0u8; hlen];
    r.read_exact(&mut raw)
        .map_err(|_| P::TruncatedHeader.of(what))?;
    let header = std::str::from_utf8(&raw).map_err(|_| P::HeaderNotText.of(what))?;
    let field = |key: &str| -> Option<&str> {
        let k = header.find(&format!("'{key}'"))?;
        let rest = header[k + key.len() + 2..].trim_start().strip_prefix(':')?;
        Some(rest.trim_start())
    };
    let descr = field("descr")
        .and_then(|r| r.strip_prefix('\''))
        .and_then(|r| r.split('\'').next())
        .ok_or(P::NoDtype.of(what))?
        .to_string();
    if field("fortran_order").is_some_and(|r| r.starts_with("True")) {
        return Err(P::FortranOrder.of(what));
    }
    let shape_txt = field("shape")
        .and_then(|r| r.strip_prefix('('))
        .and_then(|r| r.split(')').next())
        .ok_or(P::NoShape.of(what))?;
    let shape = shape_txt
        .split(',')
        .map(str::trim)
        .filter(|s| !s.is_empty())
        .map(|s| {
            s.parse::<usize>()
                .map_err(|_| P::BadShape(shape_txt.to_string()).of(what))
        })
        .collect::<NpyResult<Vec<_>>>()?;
    Ok(NpyHeader { descr, shape })
}

impl NpyHeader {
    /// Bytes per value of a float array (little-endian float32 or float64).
    pub(crate) fn float_width(&self, what: &'static str) -> NpyResult<usize> {
        match self.descr.as_str() {
            "<f4" => Ok(4),
            "<f8" => Ok(8),
            d => Err(NpyProblem::NotFloat(d.to_string()).of(what)),
        }
    }
}

/// Streams `count` little-endian floats of `width` bytes from `r` into `sink` (index, value), a
/// block at a time, then checks that the array ends there.
pub(crate) fn stream_floats(
    r: &mut impl Read,
    count: usize,
    width: usize,
    what: &'static str,
    mut sink: impl FnMut(usize, f32) -> std::result::Result<(), NpyProblem>,
) -> NpyResult<()> {
    let mut buf = vec![0u8; 64 * 1024 * width];
    let mut done = 0;
    while done < count {
        let n = (count - done).min(buf.len() / width);
        r.read_exact(&mut buf[..n * width])
            .map_err(|_| NpyProblem::Short(count).of(what))?;
        for (k, c) in buf[..n * width].chunks_exact(width).enumerate() {
            let v = if width == 4 {
                f32::from_le_bytes([c[0], c[1], c[2], c[3]])
            } else {
                let mut b = [0u8; 8];
                b.copy_from_slice(c);
                f64::from_le_bytes(b) as f32
            };
            sink(done + k, v).map_err(|p| p.of(what))?;
        }
        done += n;
    }
    ends_here(r, what)
}

pub(crate) fn ends_here(r: &mut impl Read, what: &'static str) -> NpyResult<()> {
    let mut one = [0u8; 1];
    match r.read(&mut one) {
        Ok(0) => Ok(()),
        _ => Err(NpyProblem::Long.of(what)),
    }
}

/// The values of a string array (fixed-width `<U` UTF-32 or `|S` bytes, NUL-padded), `n` of
/// them, read after its header.
pub(crate) fn read_strings(
    r: &mut impl Read,
    h: &NpyHeader,
    what: &'static str,
) -> NpyResult<Vec<String>> {
    use NpyProblem as P;
    let [n] = h.shape[..] else {
        return Err(P::NotVector(h.shape.clone()).of(what));
    };
    let d = h.descr.as_str();
    let (unicode, chars) = if let Some(w) = d.strip_prefix("<U") {
        (true, w)
    } else if let Some(w) = d.strip_prefix("|S") {
        (false, w)
    } else {
        return Err(P::NotStrings(d.to_string()).of(what));
    };
    let chars: usize = chars
        .parse()
        .map_err(|_| P::BadStringDtype(d.to_string()).of(what))?;
    if chars == 0 || chars > MAX_NAME_CHARS {
        return Err(P::NameWidth {
            chars,
            dtype: d.to_string(),
        }
        .of(what));
    }
    let item = if unicode { chars * 4 } else { chars };
    let mut c = vec![0u8; item];
    let mut out = Vec::new();
    for k in 0..n {
        r.read_exact(&mut c)
            .map_err(|_| P::NamesShort { got: k, of: n }.of(what))?;
        out.push(if unicode {
            c.chunks_exact(4)
                .map(|u| u32::from_le_bytes([u[0], u[1], u[2], u[3]]))
                .take_while(|&u| u != 0)
                .map(|u| char::from_u32(u).ok_or(P::BadChar.of(what)))
                .collect::<NpyResult<String>>()?
        } else {
            let end = c.iter().position(|&b| b == 0).unwrap_or(c.len());
            String::from_utf8(c[..end].to_vec()).map_err(|_| P::NotUtf8.of(what))?
        });
    }
    ends_here(r, what)?;
    Ok(out)
}
