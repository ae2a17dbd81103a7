//! `bpa elbow`: the elbow method on a CSV of states (the paper's Fig. 5.2).

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};

use bpa_advisor::kmeans::elbow;

use bpa_results::plot::{plot_clusters, plot_elbow};

#[derive(clap::Args)]
pub struct ElbowArgs {
    /// CSV of states: a header line, then one state per row.
    #[arg(long)]
    pub states: PathBuf,
    /// Fit k = 1..=K_MAX.
    #[arg(long, default_value_t = 9)]
    pub k_max: usize,
    /// Print {"k":[…],"sse":[…],"knee":K} instead of a table.
    #[arg(long)]
    pub json: bool,
    /// Write elbow.png and clusters.png (at the knee) into this folder.
    #[arg(long)]
    pub plot: Option<PathBuf>,
    /// Seed of k-means' initialisation.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
}

/// Reads a states CSV: returns the column names and the values, row after row.
pub fn read_states(path: &Path) -> Result<(Vec<String>, Vec<f64>)> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let mut lines = text.lines().filter(|l| !l.trim().is_empty());
    let header: Vec<String> = lines
        .next()
        .context("empty file")?
        .split(',')
        .map(|s| s.trim().to_string())
        .collect();
    let mut values = Vec::new();
    for (n, line) in lines.enumerate() {
        let row: Vec<&str> = line.split(',').collect();
        if row.len() != header.len() {
            bail!(
                "{}:{}: {} values, the header has {}",
                path.display(),
                n + 2,
                row.len(),
                header.len()
            );
        }
        for v in row {
            values.push(
                v.trim().parse::<f64>().with_context(|| {
                    format!("{}:{}: `{v}` is not a number", path.display(), n + 2)
                })?,
            );
        }
    }
    Ok((header, values))
}

pub fn main(args: &ElbowArgs) -> Result<()> {
    if args.k_max == 0 {
        bail!("--k-max must be at least 1");
    }
    let (header, states) = read_states(&args.states)?;
    let dim = header.len();
    let (curve, fits) = elbow(&states, dim, args.k_max, args.seed)?;
    if args.json {
        bpa_protocol::outln!(
            "{}",
            serde_json::json!({ "k": curve.k, "sse": curve.sse, "knee": curve.knee })
        );
    } else {
        bpa_protocol::outln!("{:>3}  {:>14}", "k", "SSE");
        for (k, sse) in curve.k.iter().zip(&curve.sse) {
            bpa_protocol::outln!(
                "{k:>3}  {sse:>14.3}{}",
                if *k == curve.knee { "  <- knee" } else { "" }
            );
        }
        bpa_protocol::outln!(
            "knee: k = {} ({} states of {dim} values)",
            curve.knee,
            states.len() / dim
        );
    }
    if let Some(dir) = &args.plot {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        let name = args
            .states
            .file_name()
            .map(|n| n.to_string_lossy().to_string())
            .unwrap_or_default();
        plot_elbow(
            &dir.join("elbow.png"),
            &curve.k,
            &curve.sse,
            curve.knee,
            &format!("Elbow method: {name}"),
        )?;
        let model = &fits[curve.knee - 1];
        let rows: Vec<&[f64]> = states.chunks(dim).collect();
        let labels: Vec<usize> = rows.iter().map(|r| model.assign(r)).collect();
        let second = if dim > 1 { 1 } else { 0 };
        let points: Vec<(f64, f64)> = rows.iter().map(|r| (r[0], r[second])).collect();
        let centroids: Vec<(f64, f64)> =
            model.centroids.iter().map(|c| (c[0], c[second])).collect();
        plot_clusters(
            &dir.join("clusters.png"),
            &points,
            &labels,
            &centroids,
            (&header[0], &header[second]),
            &format!("k-means, k = {}", curve.knee),
        )?;
        if !args.json {
            bpa_protocol::outln!(
                "wrote {} and {}",
                dir.join("elbow.png").display(),
                dir.join("clusters.png").display()
            );
        }
    }
    Ok(())
}
