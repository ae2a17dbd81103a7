//! `runs/<run>/advice.csv` of a human run: one row per step the person was asked about,
//! appended as the advisor reports them, and the person measured as an advisor from it.

use std::fs::File;
use std::io::Write;
use std::path::Path;

use anyhow::{Context, Result};
use serde::Serialize;

use bpa_protocol::messages::AdviceRecord;

use crate::episodes::open_run_csv;

/// The header of `advice.csv`.
pub const ADVICE_HEADER: &str = "episode,step,wall_ms,action,oracle_action,cluster,latency_ms";

/// One human run's `advice.csv`, opened for appending; every row is written through at once.
pub struct AdviceLog {
    file: File,
    path: std::path::PathBuf,
}

impl AdviceLog {
    /// Opens (or creates, with its header) `runs/<run>/advice.csv` under `out`.
    pub fn open(out: &Path, run: &str) -> Result<Self> {
        let (file, _) = open_run_csv(out, run, "advice.csv", ADVICE_HEADER)?;
        Ok(AdviceLog {
            file,
            path: crate::episodes::run_dir(out, run).join("advice.csv"),
        })
    }

    /// Appends one answer of the person as a row, in one write.
    pub fn append(&mut self, r: &AdviceRecord) -> Result<()> {
        let opt = |v: Option<u32>| v.map(|x| x.to_string()).unwrap_or_default();
        let line = format!(
            "{},{},{},{},{},{},{}\n",
            r.episode,
            r.step,
            r.wall_ms,
            opt(r.action.map(u32::from)),
            r.oracle_action,
            r.cluster,
            opt(r.latency_ms)
        );
        self.file
            .write_all(line.as_bytes())
            .with_context(|| format!("appending to {}", self.path.display()))?;
        Ok(())
    }
}

/// The rows of run `run`'s `advice.csv`, as the records they were written from.
pub fn read_advice(path: &Path, run: u32) -> Result<Vec<AdviceRecord>> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let mut rows = Vec::new();
    for (n, line) in text.lines().enumerate().skip(1) {
        let f: Vec<&str> = line.split(',').collect();
        let bad = || format!("{}:{}: expected {ADVICE_HEADER}", path.display(), n + 1);
        if f.len() != 7 {
            anyhow::bail!(bad());
        }
        fn opt<T: std::str::FromStr>(s: &str) -> Option<Option<T>> {
            if s.is_empty() {
                Some(None)
            } else {
                s.parse().ok().map(Some)
            }
        }
        rows.push(AdviceRecord {
            run,
            episode: f[0].parse().with_context(bad)?,
            step: f[1].parse().with_context(bad)?,
            wall_ms: f[2].parse().with_context(bad)?,
            action: opt(f[3]).with_context(bad)?,
            oracle_action: f[4].parse().with_context(bad)?,
            cluster: f[5].parse().with_context(bad)?,
            latency_ms: opt(f[6]).with_context(bad)?,
        });
    }
    Ok(rows)
}

/// A person measured as an advisor, in the terms of the paper's profiles.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct HumanMeasure {
    /// The human run.
    pub run: String,
    /// Steps the person was asked about.
    pub steps: u64,
    /// Steps they advised.
    pub advised: u64,
    /// Share of steps with advice.
    pub frequency: f64,
    /// Share of advice that agrees with the scripted oracle (`NaN` without advice).
    pub accuracy: f64,
    /// Median latency from the frame shown to the key, ms (`NaN` without any).
    pub median_latency_ms: f64,
}

/// Measures the person of `run` from its `advice.csv` rows.
pub fn measure(run: &str, rows: &[AdviceRecord]) -> HumanMeasure {
    let advised: Vec<&AdviceRecord> = rows.iter().filter(|r| r.action.is_some()).collect();
    let agree = advised
        .iter()
        .filter(|r| r.action == Some(r.oracle_action))
        .count();
    let mut latencies: Vec<u32> = rows.iter().filter_map(|r| r.latency_ms).collect();
    latencies.sort_unstable();
    let ratio = |a: usize, b: usize| {
        if b == 0 {
            f64::NAN
        } else {
            a as f64 / b as f64
        }
    };
    HumanMeasure {
        run: run.to_string(),
        steps: rows.len() as u64,
        advised: advised.len() as u64,
        frequency: ratio(advised.len(), rows.len()),
        accuracy: ratio(agree, advised.len()),
        median_latency_ms: latencies
            .get(latencies.len() / 2)
            .map_or(f64::NAN, |&l| f64::from(l)),
    }
}

/// `report.md`'s section: each person beside the paper's three simulated advisors.
pub fn markdown_section(md: &mut String, people: &[HumanMeasure]) {
    use std::fmt::Write as _;
    let pct = |v: f64| {
        if v.is_nan() {
            "–".to_string()
        } else {
            format!("{:.1} %", 100.0 * v)
        }
    };
    let _ = writeln!(md, "\n## The human advisors\n");
    let _ = writeln!(
        md,
        "Measured from each human run's `advice.csv`: frequency is the share of the steps the \
         person was asked about that they advised; accuracy, the share of their advice that \
         agrees with the scripted oracle. The paper's simulated advisors below them.\n"
    );
    let _ = writeln!(
        md,
        "| advisor | steps asked | advised | frequency | accuracy | median latency |"
    );
    let _ = writeln!(md, "|---|---|---|---|---|---|");
    for p in people {
        let latency = if p.median_latency_ms.is_nan() {
            "–".to_string()
        } else {
            format!("{:.0} ms", p.median_latency_ms)
        };
        let _ = writeln!(
            md,
            "| {} (person) | {} | {} | {} | {} | {latency} |",
            p.run,
            p.steps,
            p.advised,
            pct(p.frequency),
            pct(p.accuracy)
        );
    }
    for (name, profile) in bpa_advisor::profile::NAMED {
        let _ = writeln!(
            md,
            "| {name} (paper) | | | {} | {} | |",
            pct(profile.frequency),
            pct(profile.accuracy)
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rows_round_trip_and_the_person_is_measured_like_a_profile() {
        let dir = std::env::temp_dir().join(format!("bpa-advice-log-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let mut log = AdviceLog::open(&dir, "r").unwrap();
        let rec = |step: u32, action: Option<u8>, oracle: u8, latency: Option<u32>| AdviceRecord {
            run: 0,
            episode: 0,
            step,
            wall_ms: 1000 + u64::from(step),
            action,
            oracle_action: oracle,
            cluster: 2,
            latency_ms: latency,
        };
        // 4 steps: 3 advised, 2 of them as the oracle would.
        for r in [
            rec(0, Some(1), 1, Some(120)),
            rec(1, Some(0), 1, None),
            rec(2, None, 0, None),
            rec(3, Some(0), 0, Some(80)),
        ] {
            log.append(&r).unwrap();
        }
        let rows = read_advice(&dir.join("runs/r/advice.csv"), 0).unwrap();
        assert_eq!(rows.len(), 4);
        assert_eq!(rows[2].action, None);
        assert_eq!(rows[0].latency_ms, Some(120));
        let m = measure("r", &rows);
        assert_eq!((m.steps, m.advised), (4, 3));
        assert!((m.frequency - 0.75).abs() < 1e-12);
        assert!((m.accuracy - 2.0 / 3.0).abs() < 1e-12);
        assert_eq!(m.median_latency_ms, 120.0);
        std::fs::write(dir.join("bad.csv"), format!("{ADVICE_HEADER}\n1,2,3\n")).unwrap();
        let e = read_advice(&dir.join("bad.csv"), 0)
            .unwrap_err()
            .to_string();
        assert!(e.contains("bad.csv:2"), "{e}");
        let mut md = String::new();
        markdown_section(&mut md, &[m]);
        assert!(
            md.contains("| r (person) | 4 | 3 | 75.0 % | 66.7 % | 120 ms |"),
            "{md}"
        );
        assert!(
            md.contains("| realistic (paper) | | | 47.3 % | 94.9 % | |"),
            "{md}"
        );
        let _ = std::fs::remove_dir_all(&dir);
    }
}
