//! Retrieval settings as data: the options a user picks (voting mode, TF-IDF, ε estimate,
//! prefilter, search backend), the resolved [`RetrieveConfig`] and the [`CandidateSettings`] a
//! candidates file records. Plain types with no retrieval code, so the index, the votes, the
//! retrieval and the candidate list all read them without depending on each other.

use crate::embed::EmbedderId;
use crate::error::{Result, ScoreError};
use serde::{Deserialize, Serialize};

/// How patches vote for a database image.
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum VoteMode {
    /// Paper: each query patch's best patch per image counts once when above τ.
    PaperCount,
    /// Paper, soft vote: best similarity minus τ.
    #[default]
    PaperSoft,
    /// Reference code, `Voting.rerank`: the shortlist is the database, every neighbour within the
    /// radius votes with its cosine, TF-IDF per patch against the shortlist.
    Reference,
    /// Reference code, `Voting.query_each` (what its `register.py` evaluates): every image is the
    /// database, the query's own patches are dropped from the votes, one n_i per query image,
    /// t_p = max(0, n_pd/256 · ln((N − 1)/(n_i + 1e-5))); a prefilter then only restricts which
    /// images may be returned.
    ReferenceEach,
}

impl VoteMode {
    /// All modes, for `--help` and evaluation.
    pub const ALL: [VoteMode; 4] = [
        VoteMode::PaperCount,
        VoteMode::PaperSoft,
        VoteMode::Reference,
        VoteMode::ReferenceEach,
    ];

    /// Name used on the command line and in files.
    pub fn name(self) -> &'static str {
        match self {
            VoteMode::PaperCount => "paper-count",
            VoteMode::PaperSoft => "paper-soft",
            VoteMode::Reference => "reference",
            VoteMode::ReferenceEach => "reference-each",
        }
    }

    /// True for the reference-code conventions (TF-IDF flavour, ε estimation).
    pub fn is_reference(self) -> bool {
        matches!(self, VoteMode::Reference | VoteMode::ReferenceEach)
    }
}

/// Which radius-search backend to use.
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum SearchKind {
    /// Blocked brute-force dot products over the shortlist (default).
    #[default]
    Brute,
    /// kiddo k-d tree over all database patches.
    Kdtree,
}

/// What ranks the database images.
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum Method {
    /// Patch voting (VOP).
    #[default]
    Vop,
    /// Global descriptor similarity only (the prefilter as a retrieval baseline).
    Global,
}

/// Retrieval settings; every field is recorded in the candidates file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RetrieveConfig {
    /// Shortlist size of the global prefilter; 0 = every database image. Default 20.
    pub prefilter: usize,
    /// Candidates kept per query. Default 10.
    pub top_k: usize,
    /// Voting mode. Default `paper-soft`.
    pub mode: VoteMode,
    /// TF-IDF patch weights. Default on.
    pub tfidf: bool,
    /// Similarity threshold τ; `None` = estimate it (see [`estimate_epsilon`]).
    pub epsilon: Option<f32>,
    /// Quantile of the sampled similarities that sets τ when estimated. Default 0.5 (the median,
    /// as in the paper); the built-in embedder's histograms are all-positive and want a higher one.
    pub epsilon_quantile: f32,
    /// Seed of the ε sampling.
    pub seed: u64,
    /// Radius-search backend.
    pub search: SearchKind,
    /// Ranking method.
    pub method: Method,
    /// With `tfidf`: use the index's precomputed map weights for queries in the index instead of
    /// weights from the searched images. Default off.
    #[serde(default)]
    pub map_weights: bool,
    /// How τ is estimated when `epsilon` is not given. Default [`EpsilonEstimate::Auto`].
    #[serde(default, skip_serializing_if = "EpsilonEstimate::is_auto")]
    pub epsilon_estimate: EpsilonEstimate,
    /// The reference modes with TF-IDF: the rule that may fall back to unweighted scores
    /// (resolved: never `auto`). Files without it were made with [`TfidfFallback::Queries`].
    #[serde(
        default = "TfidfFallback::queries",
        skip_serializing_if = "TfidfFallback::is_queries"
    )]
    pub tfidf_fallback: TfidfFallback,
}

/// When the reference modes rank by unweighted scores although TF-IDF is on. A patch whose
/// neighbours lie in every database image gets weight 0; when that holds for all patches, the
/// weighted scores are all zero and rank nothing.
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum TfidfFallback {
    /// `reference` for the reference modes (the authors' retrieval from the mode alone).
    #[default]
    Auto,
    /// vop's rule: unweighted when at least half of the queries have all-zero weighted scores.
    Queries,
    /// The authors' `register.py` exactly: weighted iff fewer than ⌊S/2⌋ of the S scenes have an
    /// all-zero weighted N×N matrix. A vop run is one scene, so it always ranks unweighted.
    Reference,
}

impl TfidfFallback {
    fn queries() -> Self {
        TfidfFallback::Queries
    }
    #[allow(clippy::trivially_copy_pass_by_ref)] // serde's skip_serializing_if passes a reference
    fn is_queries(&self) -> bool {
        *self == TfidfFallback::Queries
    }
    /// The rule `mode` uses: `auto` is `reference` for the reference modes; the paper modes have
    /// no fallback (recorded as `queries`, the files' default).
    pub fn resolve(self, mode: VoteMode) -> Self {
        match (self, mode.is_reference()) {
            (_, false) => TfidfFallback::Queries,
            (TfidfFallback::Auto, true) => TfidfFallback::Reference,
            (f, true) => f,
        }
    }
}

/// How the similarity threshold τ is estimated when it is not given.
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum EpsilonEstimate {
    /// `pairs` for the paper's voting modes, `reference-channel-median` for the reference modes
    /// (the authors' retrieval from the mode alone).
    #[default]
    Auto,
    /// The paper's text (Sec. 3.3): τ = the rounded quantile of the similarities of 100 random
    /// (query patch, database patch) samples from pairs of different images.
    Pairs,
    /// τ = 1 − r, r = the rounded quantile of the cosines between patches of the same image, over
    /// 100 random images (vop's reading of the reference radius).
    WithinImage,
    /// The reference code's estimate exactly (`register.py`): over 100 random images,
    /// `cosine_similarity(d.unsqueeze(2), d.unsqueeze(1))` with torch's default `dim=1` — a
    /// per-channel quantity sign(x_jd)·Σ_i x_id / (16·‖x_·d‖) over the raw patches, not a
    /// patch-to-patch cosine; r = its lower median rounded to 0.1 (ties to even), τ = 1 − r.
    ReferenceChannelMedian,
}

impl EpsilonEstimate {
    #[allow(clippy::trivially_copy_pass_by_ref)] // serde's skip_serializing_if passes a reference
    fn is_auto(&self) -> bool {
        *self == EpsilonEstimate::Auto
    }
}

impl Default for RetrieveConfig {
    fn default() -> Self {
        RetrieveConfig {
            prefilter: 20,
            top_k: 10,
            mode: VoteMode::PaperSoft,
            tfidf: true,
            epsilon: None,
            epsilon_quantile: 0.5,
            seed: 0,
            search: SearchKind::Brute,
            method: Method::Vop,
            map_weights: false,
            epsilon_estimate: EpsilonEstimate::Auto,
            tfidf_fallback: TfidfFallback::Queries,
        }
    }
}

/// The shortlist of [`Prefilter::Auto`] in the reference modes: `register.py`'s top-20 [CLS]
/// mask (`--pre_filter 20`, its default).
pub const REFERENCE_PREFILTER: usize = 20;
/// Collections up to this size are voted exhaustively by [`Prefilter::Auto`].
pub const AUTO_PREFILTER_ALL_UP_TO: usize = 200;
/// Shortlist of [`Prefilter::Auto`] above [`AUTO_PREFILTER_ALL_UP_TO`] images (the paper's for 5k).
pub const AUTO_PREFILTER_SHORTLIST: usize = 100;

/// The global prefilter as a user asks for it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(into = "PrefilterRepr", try_from = "PrefilterRepr")]
pub enum Prefilter {
    /// Vote over every image up to [`AUTO_PREFILTER_ALL_UP_TO`] images, shortlist
    /// [`AUTO_PREFILTER_SHORTLIST`] above. On a 75-photo folder of four scenes a shortlist of 20
    /// lost a whole scene whose global descriptors resemble the others' (docs/evaluation.md).
    #[default]
    Auto,
    /// This shortlist size; 0 = off.
    Size(usize),
}

impl Prefilter {
    /// The shortlist size for a collection of `images` voted by `mode`.
    pub fn size_for(self, images: usize, mode: VoteMode) -> usize {
        match self {
            Prefilter::Auto if mode.is_reference() => REFERENCE_PREFILTER,
            p => p.size(images),
        }
    }

    /// The shortlist size for a collection of `images` in the paper's modes.
    pub fn size(self, images: usize) -> usize {
        match self {
            Prefilter::Auto if images <= AUTO_PREFILTER_ALL_UP_TO => 0,
            Prefilter::Auto => AUTO_PREFILTER_SHORTLIST,
            Prefilter::Size(n) => n,
        }
    }
}

/// Why a retrieval setting read from a file, a flag or a keyword was refused.
#[derive(Debug, thiserror::Error)]
pub enum SettingsError {
    /// A prefilter that is neither a shortlist size nor `auto`.
    #[error("expected a number or `auto`, got {0:?}")]
    Prefilter(String),
    /// Recorded settings that are not a JSON object.
    #[error("retrieval settings: expected a JSON object")]
    NotObject,
    /// Recorded settings without a field every candidates file has.
    #[error("retrieval settings: no {0}")]
    Missing(&'static str),
    /// A field of the wrong type or value.
    #[error("retrieval settings: {0}")]
    Json(#[from] serde_json::Error),
}

impl std::str::FromStr for Prefilter {
    type Err = SettingsError;
    fn from_str(s: &str) -> std::result::Result<Self, Self::Err> {
        if s == "auto" {
            return Ok(Prefilter::Auto);
        }
        s.parse()
            .map(Prefilter::Size)
            .map_err(|_| SettingsError::Prefilter(s.to_string()))
    }
}

/// TF-IDF patch weights as a user asks for them.
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum Tfidf {
    /// The embedder's default ([`crate::EmbedderId::tfidf_by_default`]).
    #[default]
    Auto,
    /// The paper's weights from the searched images.
    On,
    /// Unweighted votes.
    Off,
    /// The paper's weights precomputed at index time (`vop index --map-weights`).
    Map,
}

impl RetrieveConfig {
    /// Refuses settings that cannot work, naming the setting.
    pub fn validate(&self) -> Result<()> {
        if self.top_k == 0 {
            return Err(ScoreError::Invalid("top-k must be at least 1".into()));
        }
        if !(0.0..=1.0).contains(&self.epsilon_quantile) {
            return Err(ScoreError::Invalid(
                "the ε quantile must be in [0, 1]".into(),
            ));
        }
        if self.epsilon.is_some_and(|e| !e.is_finite()) {
            return Err(ScoreError::Invalid("ε must be a finite number".into()));
        }
        if self.mode == VoteMode::ReferenceEach && self.map_weights {
            return Err(ScoreError::Invalid(
                "map weights are per-patch shortlist weights; `reference-each` computes its own"
                    .into(),
            ));
        }
        Ok(())
    }
}

/// Which scores ranked a retrieval (recorded in the candidates file's settings).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ScoresUsed {
    /// TF-IDF-weighted votes.
    Weighted,
    /// Plain votes: TF-IDF was off, or the reference's fallback chose them.
    Unweighted,
}

/// How a candidate list was made, as its file's `# settings` line records it: the resolved
/// retrieval settings, the threshold τ they used and the embedder of the index. On disk one flat
/// JSON object with sorted keys, where `epsilon` is the τ used (given or estimated): read back,
/// `config.epsilon` is that τ.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "serde_json::Value", into = "serde_json::Value")]
pub struct CandidateSettings {
    /// The resolved retrieval settings.
    pub config: RetrieveConfig,
    /// The similarity threshold τ the votes used (given or estimated).
    pub epsilon: f32,
    /// The index's embedder.
    pub embedder: EmbedderId,
    /// The reference modes with TF-IDF: which scores ranked.
    pub scores_used: Option<ScoresUsed>,
    /// The reference modes with TF-IDF: queries whose weighted scores were all zero.
    pub all_zero_weighted_queries: Option<usize>,
}

impl From<CandidateSettings> for serde_json::Value {
    fn from(s: CandidateSettings) -> Self {
        let mut v = serde_json::to_value(&s.config).unwrap_or_default();
        if let Some(o) = v.as_object_mut() {
            o.insert("epsilon".into(), serde_json::json!(s.epsilon));
            o.insert(
                "embedder".into(),
                serde_json::to_value(&s.embedder).unwrap_or_default(),
            );
            if let Some(u) = s.scores_used {
                o.insert("scores_used".into(), serde_json::json!(u));
            }
            if let Some(z) = s.all_zero_weighted_queries {
                o.insert("all_zero_weighted_queries".into(), serde_json::json!(z));
            }
        }
        v
    }
}

impl TryFrom<serde_json::Value> for CandidateSettings {
    type Error = SettingsError;
    fn try_from(mut v: serde_json::Value) -> std::result::Result<Self, SettingsError> {
        let o = v.as_object_mut().ok_or(SettingsError::NotObject)?;
        let mut take = |k: &'static str| o.remove(k).ok_or(SettingsError::Missing(k));
        let epsilon: f32 = serde_json::from_value(take("epsilon")?)?;
        let embedder = serde_json::from_value(take("embedder")?)?;
        let scores_used = match o.remove("scores_used") {
            Some(u) => Some(serde_json::from_value(u)?),
            None => None,
        };
        let all_zero_weighted_queries = match o.remove("all_zero_weighted_queries") {
            Some(z) => Some(serde_json::from_value(z)?),
            None => None,
        };
        let mut config: RetrieveConfig = serde_json::from_value(v)?;
        config.epsilon = Some(epsilon);
        Ok(CandidateSettings {
            config,
            epsilon,
            embedder,
            scores_used,
            all_zero_weighted_queries,
        })
    }
}

/// [`Prefilter`] in files and keyword arguments: `"auto"` or a shortlist size.
#[derive(Clone, Serialize, Deserialize)]
#[serde(untagged)]
enum PrefilterRepr {
    Size(usize),
    Name(String),
}

impl From<Prefilter> for PrefilterRepr {
    fn from(p: Prefilter) -> Self {
        match p {
            Prefilter::Auto => PrefilterRepr::Name("auto".into()),
            Prefilter::Size(n) => PrefilterRepr::Size(n),
        }
    }
}

impl TryFrom<PrefilterRepr> for Prefilter {
    type Error = SettingsError;
    fn try_from(r: PrefilterRepr) -> std::result::Result<Self, SettingsError> {
        match r {
            PrefilterRepr::Size(n) => Ok(Prefilter::Size(n)),
            PrefilterRepr::Name(s) => s.parse(),
        }
    }
}
