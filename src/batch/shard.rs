//! Which part of a manifest a process takes: shard `I` of `N` takes every entry whose
//! index is ≡ I (mod N).
//!
//! Where the shard comes from, first match wins:
//! 1. `--shard I/N` on the command line;
//! 2. `JOB_COMPLETION_INDEX` (set by a Kubernetes Indexed Job in each pod) as `I`, with
//!    `N` from `--shard-count N` or else `STEREOSERVO_SHARD_COUNT` (the Job's
//!    `completions`: Kubernetes does not expose it to the pod, so the Job sets it);
//! 3. `SLURM_ARRAY_TASK_ID` with `SLURM_ARRAY_TASK_COUNT` (a Slurm job array):
//!    `I = SLURM_ARRAY_TASK_ID − SLURM_ARRAY_TASK_MIN` (0 when unset; `--array=1-4` starts
//!    at 1), `N = SLURM_ARRAY_TASK_COUNT`, or `--shard-count N` when given. The array must
//!    be a contiguous range with step 1 (`--array=0-15`, `--array=1-16%4`), so that the
//!    indices are 0..N;
//! 4. otherwise the whole manifest (shard 0 of 1), unless a count is given
//!    (`--shard-count`, `STEREOSERVO_SHARD_COUNT`) without an index: refused, since every
//!    process would then run everything.
//!
//! Every value is checked: numbers, `N ≥ 1`, `I < N`; a bad one is a [`ShardError`]
//! (exit code 2) naming the variable.

/// Shard `index` of `count`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Shard {
    /// This shard, from 0.
    pub index: usize,
    /// How many shards.
    pub count: usize,
}

/// A shard that cannot be used (exit code 2).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ShardError {
    /// A value is not a whole number ≥ 0.
    #[error("{origin}: {value:?} is not a whole number")]
    NotANumber {
        /// Where it came from (`--shard`, an environment variable).
        origin: String,
        /// The value.
        value: String,
    },
    /// `--shard` is not `I/N`.
    #[error("--shard: expected I/N (e.g. 0/4), got {0:?}")]
    Form(String),
    /// `N` is 0 or `I ≥ N`.
    #[error("{origin}: shard {index} of {count} does not exist (need 0 <= I < N, N >= 1)")]
    OutOfRange {
        /// Where it came from.
        origin: String,
        /// I.
        index: i64,
        /// N.
        count: i64,
    },
    /// A count without an index.
    #[error(
        "{0} is given but no shard index: JOB_COMPLETION_INDEX and SLURM_ARRAY_TASK_ID are unset (use --shard I/N outside a Job or array)"
    )]
    NoIndex(String),
    /// An index without a count.
    #[error(
        "JOB_COMPLETION_INDEX is set but not the shard count: give --shard-count N or STEREOSERVO_SHARD_COUNT (the Job's completions)"
    )]
    NoCount,
}

impl Shard {
    /// The whole manifest.
    pub const ALL: Shard = Shard { index: 0, count: 1 };

    /// A checked shard; `origin` names where it came from in the error.
    pub fn new(index: i64, count: i64, origin: &str) -> Result<Self, ShardError> {
        if count < 1 || index < 0 || index >= count {
            return Err(ShardError::OutOfRange {
                origin: origin.into(),
                index,
                count,
            });
        }
        Ok(Shard {
            index: index as usize,
            count: count as usize,
        })
    }

    /// Parses `I/N`.
    pub fn parse(text: &str) -> Result<Self, ShardError> {
        let Some((i, n)) = text.split_once('/') else {
            return Err(ShardError::Form(text.into()));
        };
        Shard::new(number(i, "--shard")?, number(n, "--shard")?, "--shard")
    }

    /// The shard from `--shard`, `--shard-count` and the environment (`env` looks a
    /// variable up; [`std::env::var`] in the program), in the order of the module's
    /// documentation.
    pub fn resolve(
        flag: Option<&str>,
        count_flag: Option<usize>,
        env: impl Fn(&str) -> Option<String>,
    ) -> Result<Self, ShardError> {
        if let Some(text) = flag {
            return Shard::parse(text);
        }
        let var = |name: &str| env(name).filter(|v| !v.trim().is_empty());
        let count_from = |fallback: Option<(String, &str)>| -> Result<Option<(i64, String)>, ShardError> {
            if let Some(n) = count_flag {
                return Ok(Some((n as i64, "--shard-count".into())));
            }
            match fallback {
                Some((v, name)) => Ok(Some((number(&v, name)?, name.to_string()))),
                None => Ok(None),
            }
        };
        if let Some(i) = var("JOB_COMPLETION_INDEX") {
            let index = number(&i, "JOB_COMPLETION_INDEX")?;
            let count = var("STEREOSERVO_SHARD_COUNT").map(|v| (v, "STEREOSERVO_SHARD_COUNT"));
            let Some((count, origin)) = count_from(count)? else {
                return Err(ShardError::NoCount);
            };
            return Shard::new(index, count, &format!("JOB_COMPLETION_INDEX with {origin}"));
        }
        if let Some(id) = var("SLURM_ARRAY_TASK_ID") {
            let id = number(&id, "SLURM_ARRAY_TASK_ID")?;
            let min = match var("SLURM_ARRAY_TASK_MIN") {
                Some(m) => number(&m, "SLURM_ARRAY_TASK_MIN")?,
                None => 0,
            };
            let count = var("SLURM_ARRAY_TASK_COUNT").map(|v| (v, "SLURM_ARRAY_TASK_COUNT"));
            let (count, origin) = count_from(count)?.unwrap_or((1, "SLURM_ARRAY_TASK_COUNT (unset)".into()));
            return Shard::new(
                id - min,
                count,
                &format!("SLURM_ARRAY_TASK_ID - SLURM_ARRAY_TASK_MIN with {origin}"),
            );
        }
        // A count without an index (say, an Indexed Job's pod spec in a plain Job) would
        // have every process run the whole manifest: refused.
        if let Some(origin) = count_flag
            .map(|_| "--shard-count")
            .or_else(|| var("STEREOSERVO_SHARD_COUNT").map(|_| "STEREOSERVO_SHARD_COUNT"))
        {
            return Err(ShardError::NoIndex(origin.into()));
        }
        Ok(Shard::ALL)
    }

    /// Whether entry `index` of the manifest is this shard's.
    pub fn takes(&self, index: usize) -> bool {
        index % self.count == self.index
    }
}

impl std::fmt::Display for Shard {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}/{}", self.index, self.count)
    }
}

fn number(text: &str, origin: &str) -> Result<i64, ShardError> {
    text.trim()
        .parse::<i64>()
        .ok()
        .filter(|v| *v >= 0)
        .ok_or_else(|| ShardError::NotANumber {
            origin: origin.into(),
            value: text.into(),
        })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn env_of(vars: &[(&str, &str)]) -> impl Fn(&str) -> Option<String> + use<> {
        let vars: Vec<(String, String)> = vars.iter().map(|(k, v)| (k.to_string(), v.to_string())).collect();
        move |name| vars.iter().find(|(k, _)| k == name).map(|(_, v)| v.clone())
    }

    #[test]
    fn the_flag_then_kubernetes_then_slurm_then_everything() {
        let all = [
            ("JOB_COMPLETION_INDEX", "2"),
            ("STEREOSERVO_SHARD_COUNT", "4"),
            ("SLURM_ARRAY_TASK_ID", "1"),
            ("SLURM_ARRAY_TASK_COUNT", "3"),
        ];
        let s = |i, n| Shard { index: i, count: n };
        assert_eq!(Shard::resolve(Some("1/5"), None, env_of(&all)), Ok(s(1, 5)));
        assert_eq!(Shard::resolve(None, None, env_of(&all)), Ok(s(2, 4)));
        assert_eq!(Shard::resolve(None, Some(8), env_of(&all)), Ok(s(2, 8)));
        assert_eq!(Shard::resolve(None, None, env_of(&all[2..])), Ok(s(1, 3)));
        assert_eq!(Shard::resolve(None, None, env_of(&[])), Ok(Shard::ALL));
    }

    #[test]
    fn a_slurm_array_starting_at_one_gives_indices_from_zero() {
        let env = |id: &'static str| {
            env_of(&[
                ("SLURM_ARRAY_TASK_ID", id),
                ("SLURM_ARRAY_TASK_MIN", "1"),
                ("SLURM_ARRAY_TASK_COUNT", "4"),
            ])
        };
        let got: Vec<usize> = ["1", "2", "3", "4"]
            .iter()
            .map(|id| Shard::resolve(None, None, env(id)).map(|s| s.index).unwrap_or(99))
            .collect();
        assert_eq!(got, vec![0, 1, 2, 3]);
        assert!(matches!(
            Shard::resolve(None, None, env("5")),
            Err(ShardError::OutOfRange { index: 4, count: 4, .. })
        ));
    }

    #[test]
    fn bad_values_are_refused_naming_their_origin() {
        for text in ["4/4", "0/0", "-1/3", "a/3", "3", "1/x"] {
            assert!(Shard::parse(text).is_err(), "{text}");
        }
        let e = Shard::resolve(None, None, env_of(&[("JOB_COMPLETION_INDEX", "x")])).unwrap_err();
        assert!(e.to_string().contains("JOB_COMPLETION_INDEX"), "{e}");
        assert_eq!(
            Shard::resolve(None, None, env_of(&[("JOB_COMPLETION_INDEX", "0")])),
            Err(ShardError::NoCount)
        );
        let e = Shard::resolve(
            None,
            None,
            env_of(&[("JOB_COMPLETION_INDEX", "4"), ("STEREOSERVO_SHARD_COUNT", "4")]),
        )
        .unwrap_err();
        assert!(e.to_string().contains("STEREOSERVO_SHARD_COUNT"), "{e}");
        assert!(Shard::resolve(None, Some(0), env_of(&[])).is_err());
        assert_eq!(
            Shard::resolve(None, Some(4), env_of(&[])),
            Err(ShardError::NoIndex("--shard-count".into()))
        );
        assert_eq!(
            Shard::resolve(None, None, env_of(&[("STEREOSERVO_SHARD_COUNT", "4")])),
            Err(ShardError::NoIndex("STEREOSERVO_SHARD_COUNT".into()))
        );
    }

    #[test]
    fn shards_partition_the_entries() {
        let n = 4;
        for i in 0..23 {
            let owners = (0..n).filter(|&k| Shard { index: k, count: n }.takes(i)).count();
            assert_eq!(owners, 1, "entry {i}");
        }
    }
}
