//! The ONNX backend: DINOv2 + VOP head (or any model with the same contract) through ONNX Runtime.
//!
//! Contract (checked at load, see `docs/formats.md`):
//! - input `image`: f32 `[B, 3, 224, 224]`, values in [0, 1], laid out as the model's metadata key
//!   `vop_layout` says (`reference`, the default, or `paper`);
//! - output `patches`: f32 `[B, 256, D]`; output `global`: f32 `[B, G]`.
//!
//! The runtime library is loaded at run time (ort's `load-dynamic`): from `--ort-lib` or
//! `ORT_DYLIB_PATH`. The PyPI `onnxruntime` wheel ships it as `onnxruntime/capi/libonnxruntime.so.*`.

use crate::embed::{Embedder, EmbedderId, Embedding};
use crate::error::{Result, ScoreError};
use crate::import::F16_MAX;
use crate::preprocess::{Layout, Preprocessed, INPUT_SIDE};
use crate::PATCHES;
use ort::session::Session;
use ort::value::{Tensor, ValueType};
use std::path::Path;
use std::sync::{Mutex, OnceLock};

/// How to install the runtime, appended to library errors.
const INSTALL_HINT: &str =
    "install it with `pip install onnxruntime==1.31.1` and point ORT_DYLIB_PATH \
(or --ort-lib) at site-packages/onnxruntime/capi/libonnxruntime.so.1.31.1";

static RUNTIME: OnceLock<std::result::Result<ort::environment::Environment, RuntimeError>> =
    OnceLock::new();

/// Why the ONNX Runtime library could not be loaded; kept for the process, since a second try
/// would fail the same way.
#[derive(Debug, thiserror::Error)]
enum RuntimeError {
    #[error("no onnxruntime library given: {INSTALL_HINT}")]
    NotGiven,
    #[error("onnxruntime library {} does not exist: {INSTALL_HINT}", .0.display())]
    Missing(std::path::PathBuf),
    #[error("cannot load onnxruntime from {}: {reason}; {INSTALL_HINT}", .path.display())]
    Load {
        path: std::path::PathBuf,
        reason: String,
    },
    #[error("onnxruntime from {} is unusable: {reason}; {INSTALL_HINT}", .path.display())]
    Unusable {
        path: std::path::PathBuf,
        reason: String,
    },
}

fn onnx_err(e: impl std::fmt::Display) -> ScoreError {
    ScoreError::Onnx(e.to_string())
}

/// Loads the ONNX Runtime library once per process.
fn runtime(lib: Option<&Path>) -> Result<&'static ort::environment::Environment> {
    let r = RUNTIME.get_or_init(|| {
        let path = match lib {
            Some(p) => p.to_path_buf(),
            None => match std::env::var_os("ORT_DYLIB_PATH") {
                Some(p) => p.into(),
                None => return Err(RuntimeError::NotGiven),
            },
        };
        if !path.is_file() {
            return Err(RuntimeError::Missing(path));
        }
        let builder = match ort::init_from(&path) {
            Ok(b) => b,
            Err(e) => {
                let reason = e.to_string();
                return Err(RuntimeError::Load { path, reason });
            }
        };
        builder.build().map_err(|e| RuntimeError::Unusable {
            reason: e.to_string(),
            path,
        })
    });
    r.as_ref().map_err(|e| ScoreError::Onnx(e.to_string()))
}

/// DINOv2 + VOP head (or a model of the same contract) run by ONNX Runtime.
pub struct OnnxEmbedder {
    session: Mutex<Session>,
    id: EmbedderId,
    batch: usize,
    /// The model takes the patch centres as its `centres` input.
    centres: bool,
}

impl std::fmt::Debug for OnnxEmbedder {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("OnnxEmbedder")
            .field("id", &self.id)
            .finish_non_exhaustive()
    }
}

fn tensor_shape(t: &ValueType) -> Option<Vec<i64>> {
    match t {
        ValueType::Tensor { ty, shape, .. } if *ty == ort::value::TensorElementType::Float32 => {
            Some(shape.iter().copied().collect())
        }
        _ => None,
    }
}

impl OnnxEmbedder {
    /// Loads `model`, checks its contract and records its BLAKE3 hash as identity.
    pub fn load(model: &Path, lib: Option<&Path>, batch: usize) -> Result<Self> {
        let env = runtime(lib)?;
        let bytes = std::fs::read(model).map_err(|e| ScoreError::read(model, e))?;
        let name = model.display().to_string();
        let bad = |r: String| ScoreError::Onnx(format!("{name}: {r}"));
        let threads = rayon::current_num_threads().max(1);
        let session = Session::builder(env)
            .map_err(onnx_err)?
            .with_intra_threads(threads)
            .map_err(|e| bad(e.to_string()))?
            .commit_from_memory(&bytes)
            .map_err(|e| {
                bad(format!(
                    "not a loadable ONNX model: {}",
                    first_line(&e.to_string())
                ))
            })?;
        let input = session
            .inputs()
            .iter()
            .find(|i| i.name() == "image")
            .ok_or_else(|| bad("model has no input named `image`".into()))?;
        let ishape = tensor_shape(input.dtype())
            .ok_or_else(|| bad("input `image` is not an f32 tensor".into()))?;
        let side = INPUT_SIDE as i64;
        if ishape.len() != 4 || ishape[1] != 3 || ishape[2] != side || ishape[3] != side {
            return Err(bad(format!(
                "input `image` has shape {ishape:?}, expected [B, 3, 224, 224]"
            )));
        }
        // Optional second input: the patch centres of each image (256 × 2), so the VOP head sees
        // the content size of non-square photos as the reference does. Older models without it
        // carry the square-grid centres as a constant.
        let centres = match session.inputs().iter().find(|i| i.name() == "centres") {
            None => false,
            Some(c) => {
                let s = tensor_shape(c.dtype())
                    .ok_or_else(|| bad("input `centres` is not an f32 tensor".into()))?;
                if s.len() != 3 || s[1] != PATCHES as i64 || s[2] != 2 {
                    return Err(bad(format!(
                        "input `centres` has shape {s:?}, expected [B, 256, 2]"
                    )));
                }
                true
            }
        };
        let out = |n: &str| -> Result<Vec<i64>> {
            let o = session
                .outputs()
                .iter()
                .find(|o| o.name() == n)
                .ok_or_else(|| bad(format!("model has no output named `{n}`")))?;
            tensor_shape(o.dtype()).ok_or_else(|| bad(format!("output `{n}` is not an f32 tensor")))
        };
        let pshape = out("patches")?;
        if pshape.len() != 3 || pshape[1] != PATCHES as i64 || pshape[2] <= 0 {
            return Err(bad(format!(
                "output `patches` has shape {pshape:?}, expected [B, 256, D] with a fixed D"
            )));
        }
        let gshape = out("global")?;
        if gshape.len() != 2 || gshape[1] <= 0 {
            return Err(bad(format!(
                "output `global` has shape {gshape:?}, expected [B, G] with a fixed G"
            )));
        }
        let meta = session.metadata().map_err(onnx_err)?;
        let layout = match meta.custom("vop_layout").as_deref() {
            None | Some("reference") => Layout::Reference,
            Some("paper") => Layout::Paper,
            Some(other) => {
                return Err(bad(format!(
                    "metadata vop_layout = {other:?}, expected reference or paper"
                )))
            }
        };
        let id = EmbedderId {
            name: "onnx".into(),
            // 3: patches stored as the model gives them and normalised when read, so the
            // reference radius estimate sees the raw descriptors (2 stored them normalised);
            // 2: global descriptors stored raw (1 stored them L2-normalised).
            version: 3,
            model_hash: Some(blake3::hash(&bytes).to_hex().to_string()),
            dim: pshape[2] as usize,
            global_dim: gshape[1] as usize,
            layout,
        };
        drop(meta);
        Ok(OnnxEmbedder {
            session: Mutex::new(session),
            id,
            batch: batch.max(1),
            centres,
        })
    }

    /// Whether the model takes the patch centres as its `centres` input.
    pub fn takes_centres(&self) -> bool {
        self.centres
    }

    /// Raw model outputs for a batch: (patches B×256×D, global B×G), before normalisation.
    pub fn run_raw(&self, inputs: &[Preprocessed]) -> Result<(Vec<f32>, Vec<f32>)> {
        let n = INPUT_SIDE * INPUT_SIDE * 3;
        let mut data = Vec::with_capacity(inputs.len() * n);
        for p in inputs {
            data.extend_from_slice(&p.chw);
        }
        let shape = [inputs.len(), 3, INPUT_SIDE, INPUT_SIDE];
        let tensor = Tensor::from_array((shape, data)).map_err(onnx_err)?;
        let mut session = self
            .session
            .lock()
            .map_err(|_| ScoreError::Onnx("session poisoned".into()))?;
        let outputs = if self.centres {
            let c: Vec<f32> = inputs.iter().flat_map(Preprocessed::head_centres).collect();
            let centres = Tensor::from_array(([inputs.len(), PATCHES, 2], c)).map_err(onnx_err)?;
            session
                .run(ort::inputs!["image" => tensor, "centres" => centres])
                .map_err(onnx_err)?
        } else {
            session
                .run(ort::inputs!["image" => tensor])
                .map_err(onnx_err)?
        };
        let (_, patches) = outputs["patches"]
            .try_extract_tensor::<f32>()
            .map_err(onnx_err)?;
        let (_, global) = outputs["global"]
            .try_extract_tensor::<f32>()
            .map_err(onnx_err)?;
        let (dp, dg) = (
            PATCHES * self.id.dim * inputs.len(),
            self.id.global_dim * inputs.len(),
        );
        if patches.len() != dp || global.len() != dg {
            return Err(ScoreError::Onnx(format!(
                "model returned {} patch and {} global values for {} images, expected {dp} and {dg}",
                patches.len(),
                global.len(),
                inputs.len()
            )));
        }
        Ok((patches.to_vec(), global.to_vec()))
    }
}

fn first_line(s: &str) -> &str {
    s.lines().next().unwrap_or(s)
}

impl Embedder for OnnxEmbedder {
    fn id(&self) -> EmbedderId {
        self.id.clone()
    }

    fn batch_size(&self) -> usize {
        self.batch
    }

    fn embed_batch(&self, inputs: &[Preprocessed]) -> Result<Vec<Embedding>> {
        let mut out = Vec::with_capacity(inputs.len());
        for chunk in inputs.chunks(self.batch) {
            let (patches, global) = self.run_raw(chunk)?;
            let (pd, gd) = (PATCHES * self.id.dim, self.id.global_dim);
            for b in 0..chunk.len() {
                // Patches are kept as the model gives them (the index normalises them when
                // read): the authors' radius estimate is a statistic of the raw descriptors.
                let p = patches[b * pd..(b + 1) * pd].to_vec();
                if let Some(v) = p.iter().find(|v| !v.is_finite() || v.abs() > F16_MAX) {
                    return Err(ScoreError::Onnx(format!(
                        "the model gave the patch value {v}: not finite or beyond ±65504, which \
                         f16 storage cannot hold"
                    )));
                }
                // The [CLS] token is kept as the model gives it: the reference prefilter ranks
                // by its raw dot product, the other modes normalise it (cosine).
                let g = global[b * gd..(b + 1) * gd].to_vec();
                out.push(Embedding {
                    patches: p,
                    global: g,
                });
            }
        }
        Ok(out)
    }
}
