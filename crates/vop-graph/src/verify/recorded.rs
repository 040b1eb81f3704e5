//! Verifications made elsewhere: the builder's decisions without its RANSACs.

use super::verified_file::{Recorded, VerifiedFile};
use super::{Verification, Verifier, VerifierRecord};
use crate::error::{GraphError, Result};
use std::collections::HashMap;

/// Complete verifications read from [`super::verified_file`]s (`vop verify` run by any
/// scheduler). A pair with no record is [`GraphError::NotVerified`], which makes the builder stop
/// and list what it needs ([`crate::BuildResult::pending`]); a record made with another pair seed
/// is refused. With every pair it asks for recorded, a build equals one with the verifier that
/// made the records in-process.
#[derive(Debug, Default)]
pub struct RecordedVerifier {
    records: HashMap<(usize, usize), Recorded>,
    settings: Option<VerifierRecord>,
    /// Records handed over by [`RecordedVerifier::take`], no longer held.
    taken: usize,
}

impl RecordedVerifier {
    /// Joins the records of `files` (names resolved against `names`, builder order). The files
    /// must come from verifiers with the same settings.
    pub fn read(paths: &[std::path::PathBuf], names: &[String]) -> Result<Self> {
        let mut out = RecordedVerifier::default();
        for p in paths {
            out.add(
                super::verified_file::read(p, names)?,
                &p.display().to_string(),
            )?;
        }
        Ok(out)
    }

    /// Adds the records of one file (`origin` names it in errors).
    pub fn add(&mut self, file: VerifiedFile, origin: &str) -> Result<()> {
        match &self.settings {
            Some(s) if *s != file.verifier => {
                return Err(GraphError::Invalid(format!(
                    "{origin}: made with other verifier settings than the files before it"
                )))
            }
            _ => self.settings = Some(file.verifier),
        }
        self.records.extend(file.records);
        Ok(())
    }

    /// Checks that every record was made with this run's seed (`vop verify --seed` and the same
    /// candidates file): its pair seeds are [`super::pair_seed`] of `seed` and the positions.
    pub fn check_seed(&self, seed: u64, names: &[String]) -> Result<()> {
        check_seeds(&self.records, seed, names, "")
    }

    /// [`RecordedVerifier::add`] after checking the file's seeds as [`RecordedVerifier::check_seed`]
    /// does: a file made with another seed adds nothing.
    pub fn add_checked(
        &mut self,
        file: VerifiedFile,
        origin: &str,
        seed: u64,
        names: &[String],
    ) -> Result<()> {
        check_seeds(&file.records, seed, names, &format!("{origin}: "))?;
        self.add(file, origin)
    }

    /// Whether the pair (lo, hi) is recorded.
    pub fn has(&self, a: usize, b: usize) -> bool {
        self.records.contains_key(&(a, b))
    }

    /// The settings of the verifier that made the records (`None` without files).
    pub fn settings(&self) -> Option<&VerifierRecord> {
        self.settings.as_ref()
    }

    /// Pairs recorded (those handed over by [`RecordedVerifier::take`] included).
    pub fn len(&self) -> usize {
        self.records.len() + self.taken
    }

    /// Whether nothing is recorded.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// [`Verifier::verify`] that hands the record over instead of copying it: a builder that
    /// keeps every answer (the planner's) then holds each verification once, within its
    /// [`crate::Verifications`] budget, not twice. The pair is not [`RecordedVerifier::has`]
    /// afterwards.
    pub fn take(&mut self, a: usize, b: usize, seed: u64) -> Result<Verification> {
        let r = self.verify(a, b, seed);
        if r.is_ok() || matches!(r, Err(GraphError::Verify(_))) {
            self.records.remove(&(a.min(b), a.max(b)));
            self.taken += 1;
        }
        r
    }
}

impl Verifier for RecordedVerifier {
    fn verify(&self, a: usize, b: usize, seed: u64) -> Result<Verification> {
        let k = (a.min(b), a.max(b));
        let Some(r) = self.records.get(&k) else {
            return Err(GraphError::NotVerified { a: k.0, b: k.1 });
        };
        if r.seed != seed {
            return Err(GraphError::Invalid(format!(
                "pair ({}, {}) was verified with seed {} but this run's pair seed is {seed} \
                 (another --seed, or another candidates file)",
                k.0, k.1, r.seed
            )));
        }
        r.result.clone().map_err(GraphError::Verify)
    }
}

/// Refuses `records` when any was made with another seed than `seed` (`origin` heads the error).
fn check_seeds(
    records: &HashMap<(usize, usize), Recorded>,
    seed: u64,
    names: &[String],
    origin: &str,
) -> Result<()> {
    let mut wrong: Vec<&(usize, usize)> = records
        .iter()
        .filter(|(k, r)| r.seed != super::pair_seed(seed, k.0, k.1))
        .map(|(k, _)| k)
        .collect();
    wrong.sort_unstable();
    match wrong.first() {
        None => Ok(()),
        Some(&&(a, b)) => Err(GraphError::Invalid(format!(
            "{origin}{} recorded verifications (first: {} {}) were made with another --seed or \
             another candidates file than this run",
            wrong.len(),
            names[a],
            names[b]
        ))),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::verify::pair_seed;

    #[test]
    fn a_taken_record_is_handed_over_once() {
        let v = Verification {
            inliers: 40,
            inlier_matches: vec![[1, 2]; 40],
            ..Verification::default()
        };
        let records = [(0, 1), (1, 2)]
            .into_iter()
            .map(|(a, b)| {
                let r = Recorded {
                    seed: pair_seed(7, a, b),
                    result: Ok(v.clone()),
                };
                ((a, b), r)
            })
            .collect();
        let mut r = RecordedVerifier::default();
        r.add(
            VerifiedFile {
                verifier: VerifierRecord::default(),
                records,
            },
            "test",
        )
        .unwrap();
        // Another seed is refused and keeps the record.
        assert!(matches!(r.take(1, 0, 1), Err(GraphError::Invalid(_))));
        assert!(r.has(0, 1));
        assert_eq!(r.take(1, 0, pair_seed(7, 0, 1)).unwrap(), v);
        assert!(!r.has(0, 1) && r.has(1, 2));
        assert_eq!(r.len(), 2, "a taken record still counts as read");
        assert!(matches!(
            r.verify(0, 1, pair_seed(7, 0, 1)),
            Err(GraphError::NotVerified { a: 0, b: 1 })
        ));
        assert_eq!(r.verify(1, 2, pair_seed(7, 1, 2)).unwrap(), v);
    }
}
