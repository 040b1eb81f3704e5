//! One request per `vop` command: where its inputs and outputs are, and the settings of its
//! stages ([`crate::settings`]). [`from_json`] reads one from keyword arguments (the Python
//! package), refusing a name no field has.

use crate::settings::{EmbedSettings, GraphSettings, RetrieveSettings, VerifierSettings};
use serde::{Deserialize, Serialize};
use std::path::PathBuf;
use vop_score::bow::BowFeatures;

/// `vop index`: every image under `image_dir` embedded into the index file `out`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "clap", derive(clap::Args))]
pub struct IndexRequest {
    /// Folder of images (searched recursively for .jpg, .jpeg, .png).
    pub image_dir: PathBuf,
    /// Index file to write (atomically).
    #[cfg_attr(feature = "clap", arg(long))]
    pub out: PathBuf,
    /// Add only images not yet in the existing index at --out (old embeddings are kept as they are).
    #[cfg_attr(feature = "clap", arg(long))]
    #[serde(default)]
    pub append: bool,
    /// Write a resumable checkpoint (OUT.partial) after every N embedded images; an interrupted
    /// run restarts from it. Default: every 5 % of the images, at least 32.
    #[cfg_attr(feature = "clap", arg(long))]
    #[serde(default)]
    pub checkpoint_every: Option<usize>,
    /// Also precompute map-side TF-IDF weights (each image's patches against a seeded sample of
    /// --map-sample other images, at the ε and TF-IDF flavour that `vop retrieve` uses by default
    /// with the same --seed); `vop retrieve --tfidf map` then uses them instead of weights from the
    /// shortlist. Costs about one retrieval with a prefilter of --map-sample.
    #[cfg_attr(feature = "clap", arg(long))]
    #[serde(default)]
    pub map_weights: bool,
    /// Database images sampled per image for --map-weights.
    #[cfg_attr(feature = "clap", arg(long, default_value_t = 100))]
    #[serde(default = "default_map_sample")]
    pub map_sample: usize,
    /// Embed only shard I of N (`I/N`, 0-based): the I-th of N contiguous slices of the images in
    /// content order (names play no part), so N machines (a Slurm array, a shell loop) index one
    /// collection; `vop merge` joins them into exactly the index a single run writes. The
    /// bag-of-words embedder needs --vocab.
    #[cfg_attr(feature = "clap", arg(long, value_parser = parse_shard))]
    #[serde(default)]
    pub shard: Option<(usize, usize)>,
    /// Embed with this vocabulary (`vop vocab`) instead of learning one.
    #[cfg_attr(feature = "clap", arg(long))]
    #[serde(default)]
    pub vocab: Option<PathBuf>,
    /// How images become embeddings.
    #[cfg_attr(feature = "clap", command(flatten))]
    #[serde(flatten)]
    pub embed: EmbedSettings,
}

/// `vop vocab`: the bag-of-words vocabulary of a collection, for sharded indexing.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "clap", derive(clap::Args))]
pub struct VocabRequest {
    /// Folder of images (the whole collection).
    pub image_dir: PathBuf,
    /// Vocabulary file to write (JSON, docs/formats.md).
    #[cfg_attr(feature = "clap", arg(long))]
    pub out: PathBuf,
    /// Learn it from the embedder's own features or the verifier's (`vop index --bow-features`).
    #[cfg_attr(feature = "clap", arg(long, value_enum, default_value_t = BowFeatures::Own))]
    #[serde(default)]
    pub bow_features: BowFeatures,
}

/// `vop merge`: index shards, or candidates files of query slices, joined into one.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "clap", derive(clap::Args))]
pub struct MergeRequest {
    /// The shard files: all index files, or all candidates files.
    #[cfg_attr(feature = "clap", arg(required = true))]
    pub shards: Vec<PathBuf>,
    /// Index file to write.
    #[cfg_attr(feature = "clap", arg(long))]
    pub out: PathBuf,
}

/// `vop retrieve`: ranked candidate pairs from an index.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "clap", derive(clap::Args))]
pub struct RetrieveRequest {
    /// Index file written by `vop index`.
    pub index: PathBuf,
    /// Candidates file to write (`query db score rank` lines, see docs/formats.md). Required on
    /// the command line; from Python none means the candidates come back as arrays only.
    #[cfg_attr(feature = "clap", arg(long, required = true))]
    #[serde(default)]
    pub out: Option<PathBuf>,
    /// Rank only queries that are not in this earlier index (after `vop index --append`).
    #[cfg_attr(feature = "clap", arg(long))]
    #[serde(default)]
    pub new_only: Option<PathBuf>,
    /// Rank only query slice I of N (`I/N`, 0-based, contiguous in index order) against the whole
    /// index; `vop merge` joins the N candidates files into exactly the single run's file.
    #[cfg_attr(feature = "clap", arg(long, value_parser = parse_shard, conflicts_with = "new_only"))]
    #[serde(default)]
    pub queries: Option<(usize, usize)>,
    /// Keep each unordered pair once (its best-ranked direction).
    #[cfg_attr(feature = "clap", arg(long))]
    #[serde(default)]
    pub dedup: bool,
    /// How candidates are ranked.
    #[cfg_attr(feature = "clap", command(flatten))]
    #[serde(flatten)]
    pub retrieve: RetrieveSettings,
}

/// `vop graph`: candidates verified into a pose graph, its pairs written.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "clap", derive(clap::Args))]
pub struct GraphRequest {
    /// Candidates file from `vop retrieve`, or any hloc/COLMAP pairs file.
    pub candidates: PathBuf,
    /// Image root the names are relative to.
    #[cfg_attr(feature = "clap", arg(long))]
    pub images: PathBuf,
    /// The index the candidates came from: gives the rerun recording its patch-vote heat maps.
    #[cfg_attr(feature = "clap", arg(long))]
    pub index: Option<PathBuf>,
    /// Pairs file to write.
    #[cfg_attr(feature = "clap", arg(long))]
    pub out: PathBuf,
    /// Verifications made elsewhere (`vop verify` outputs; a folder means every `*.jsonl` in
    /// it), instead of verifying here. The builder stops at the first round that needs pairs not
    /// in them and writes those to --plan; verify them, add the file and run again. When nothing
    /// is missing, every output is exactly what an in-process run writes.
    #[cfg_attr(feature = "clap", arg(long, num_args = 1.., value_name = "FILE_OR_DIR"))]
    #[serde(default)]
    pub verified: Vec<PathBuf>,
    /// With --verified: where to write the pairs still to verify (`nameA nameB` lines; an empty
    /// file once the graph is complete).
    #[cfg_attr(feature = "clap", arg(long, requires = "verified"))]
    #[serde(default)]
    pub plan: Option<PathBuf>,
    /// With --verified and --plan: run every round from here, the builder kept in memory between
    /// them (each record read once, no replay): after writing each plan, run CMD through `sh -c`
    /// with VOP_PLAN (the plan), VOP_ROUND (0, 1, …) and VOP_PENDING (its pairs) set, to verify
    /// the plan into the --verified folder (say an `sbatch --wait` array of `vop verify` shards);
    /// then go on until the graph is complete. A command that fails stops the run.
    #[cfg_attr(feature = "clap", arg(long, requires = "plan", value_name = "CMD"))]
    #[serde(default)]
    pub each_round: Option<String>,
    /// How the graph is built and what is written.
    #[cfg_attr(feature = "clap", command(flatten))]
    #[serde(flatten)]
    pub graph: GraphSettings,
}

/// `vop verify`: a list of pairs verified into a verified-pairs file (one builder round).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "clap", derive(clap::Args))]
pub struct VerifyRequest {
    /// The candidates file the graph stage reads: its image order sets each pair's RANSAC seed.
    pub candidates: PathBuf,
    /// Image root the names are relative to.
    #[cfg_attr(feature = "clap", arg(long))]
    pub images: PathBuf,
    /// Pairs to verify: a `vop graph --plan` file or any pairs file (`nameA nameB` lines).
    #[cfg_attr(feature = "clap", arg(long))]
    pub pairs: PathBuf,
    /// Verified-pairs file to write, atomically (JSON lines, docs/formats.md).
    #[cfg_attr(feature = "clap", arg(long))]
    pub out: PathBuf,
    /// Verify only slice I of N of the pairs (`I/N`, 0-based, contiguous in file order).
    #[cfg_attr(feature = "clap", arg(long, value_parser = parse_shard))]
    #[serde(default)]
    pub shard: Option<(usize, usize)>,
    /// How pairs are verified.
    #[cfg_attr(feature = "clap", command(flatten))]
    #[serde(flatten)]
    pub verify: VerifierSettings,
}

/// `vop features`: the built-in verifier's features of a folder (or a shard) into a cache.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "clap", derive(clap::Args))]
pub struct FeaturesRequest {
    /// Folder of images (searched recursively).
    pub image_dir: PathBuf,
    /// Extract only shard I of N of the images in content order (`I/N`, 0-based).
    #[cfg_attr(feature = "clap", arg(long, value_parser = parse_shard))]
    #[serde(default)]
    pub shard: Option<(usize, usize)>,
    /// How pairs are verified.
    #[cfg_attr(feature = "clap", command(flatten))]
    #[serde(flatten)]
    pub verify: VerifierSettings,
}

/// `vop positions`: the candidates' photo positions, read once into a file for `vop graph
/// --positions`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "clap", derive(clap::Args))]
pub struct PositionsRequest {
    /// Candidates file (its photos, in its order).
    pub candidates: PathBuf,
    /// Folder the candidates' image names are relative to.
    #[cfg_attr(feature = "clap", arg(long))]
    pub images: PathBuf,
    /// Positions file to write (JSON, docs/formats.md).
    #[cfg_attr(feature = "clap", arg(long))]
    pub out: PathBuf,
    /// Positions from a CSV file instead of EXIF (as `vop graph --pose-prior`).
    #[cfg_attr(feature = "clap", arg(long))]
    #[serde(default)]
    pub pose_prior: Option<PathBuf>,
}

/// `vop pairs`: index, retrieve and graph in one go, images → pairs file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "clap", derive(clap::Args))]
pub struct PairsRequest {
    /// Folder of images (searched recursively).
    pub image_dir: PathBuf,
    /// Pairs file to write.
    #[cfg_attr(feature = "clap", arg(long))]
    pub out: PathBuf,
    /// Also keep the index here.
    #[cfg_attr(feature = "clap", arg(long))]
    #[serde(default)]
    pub save_index: Option<PathBuf>,
    /// Also keep the candidates here.
    #[cfg_attr(feature = "clap", arg(long))]
    #[serde(default)]
    pub save_candidates: Option<PathBuf>,
    /// Memory for the index, in MiB. Default 512. A larger index (about 0.16 MiB per photo) is
    /// built in a file (--save-index, else a temporary one in --spill-dir) and memory-mapped:
    /// results are the same for any value.
    #[cfg_attr(feature = "clap", arg(long, value_name = "MIB"))]
    #[serde(default)]
    pub index_memory: Option<u64>,
    /// How images become embeddings.
    #[cfg_attr(feature = "clap", command(flatten))]
    #[serde(flatten)]
    pub embed: EmbedSettings,
    /// How candidates are ranked.
    #[cfg_attr(feature = "clap", command(flatten))]
    #[serde(flatten)]
    pub retrieve: RetrieveSettings,
    /// How the graph is built and what is written.
    #[cfg_attr(feature = "clap", command(flatten))]
    #[serde(flatten)]
    pub graph: GraphSettings,
}

fn default_map_sample() -> usize {
    100
}

/// Why a request given as text (a shard) or as keywords (the Python package) is refused: a usage
/// error ([`crate::PipelineError::Usage`] in the pipeline, exit code 1).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum RequestError {
    /// A shard that is not `I/N`.
    #[error("expected I/N, got {0:?}")]
    NotAShard(String),
    /// `I` of `I/N` is no number.
    #[error("bad shard index {0:?}")]
    ShardIndex(String),
    /// `N` of `I/N` is no number.
    #[error("bad shard count {0:?}")]
    ShardCount(String),
    /// A shard outside 0 ≤ I < N.
    #[error("shard {index}/{count}: need 0 ≤ I < N")]
    ShardOutOfRange {
        /// I.
        index: usize,
        /// N.
        count: usize,
    },
    /// Keywords that are not a JSON object.
    #[error("{what}: expected keyword arguments")]
    NotKeywords {
        /// The call (`vop.pairs`, …).
        what: String,
    },
    /// A keyword the request has, with a value of the wrong type or out of range.
    #[error("{what}: option {option:?}: {message}")]
    BadValue {
        /// The call.
        what: String,
        /// The keyword.
        option: String,
        /// serde's reason.
        message: String,
    },
    /// Keywords that do not make a request, with no one keyword to blame (a missing one).
    #[error("{what}: {message}")]
    Unreadable {
        /// The call.
        what: String,
        /// serde's reason.
        message: String,
    },
    /// A command name no request has (the Python package's dispatch).
    #[error("no command {0:?}")]
    UnknownCommand(String),
    /// A keyword that is no field of the request (refused rather than dropped).
    #[error("{what}: unknown option {option:?}")]
    UnknownOption {
        /// The call.
        what: String,
        /// The keyword.
        option: String,
    },
}

impl From<RequestError> for crate::error::PipelineError {
    fn from(e: RequestError) -> Self {
        crate::error::PipelineError::Usage(e.to_string())
    }
}

/// `I/N` with I < N (a shard or a query slice).
pub fn parse_shard(s: &str) -> Result<(usize, usize), RequestError> {
    let (i, n) = s
        .split_once('/')
        .ok_or_else(|| RequestError::NotAShard(s.to_string()))?;
    let (i, n): (usize, usize) = (
        i.trim()
            .parse()
            .map_err(|_| RequestError::ShardIndex(i.to_string()))?,
        n.trim()
            .parse()
            .map_err(|_| RequestError::ShardCount(n.to_string()))?,
    );
    check_shard((i, n))?;
    Ok((i, n))
}

/// Refuses a shard `(i, n)` outside 0 ≤ i < n.
pub fn check_shard((index, count): (usize, usize)) -> Result<(), RequestError> {
    if count == 0 || index >= count {
        return Err(RequestError::ShardOutOfRange { index, count });
    }
    Ok(())
}

/// A request from a JSON object of field names (the Python package's keyword arguments): absent
/// fields take the command line's defaults, a name that is no field of the request is refused
/// (rather than dropped), and so is a value of the wrong type.
pub fn from_json<T>(what: &str, value: &serde_json::Value) -> Result<T, RequestError>
where
    T: serde::de::DeserializeOwned + Serialize,
{
    let what = what.to_string();
    let given: Vec<String> = match value {
        serde_json::Value::Object(m) => m.keys().cloned().collect(),
        _ => return Err(RequestError::NotKeywords { what }),
    };
    let request: T = match T::deserialize(value) {
        Ok(r) => r,
        Err(e) => {
            // serde does not name the field of a flattened setting: find the one whose value is
            // wrong (the request reads without it).
            let culprit = given.iter().find(|k| {
                let mut without = value.clone();
                without.as_object_mut().map(|m| m.remove(k.as_str()));
                T::deserialize(&without).is_ok()
            });
            let message = e.to_string();
            return Err(match culprit {
                Some(k) => RequestError::BadValue {
                    what,
                    option: k.clone(),
                    message,
                },
                None => RequestError::Unreadable { what, message },
            });
        }
    };
    // Every field comes back on serialising (as null when unset), so a given name that does
    // not is one the request does not have.
    let known = serde_json::to_value(&request).map_err(|e| RequestError::Unreadable {
        what: what.clone(),
        message: e.to_string(),
    })?;
    if let Some(unknown) = given.iter().find(|k| known.get(k.as_str()).is_none()) {
        return Err(RequestError::UnknownOption {
            what,
            option: unknown.clone(),
        });
    }
    Ok(request)
}
