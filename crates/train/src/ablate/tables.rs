//! The ablation's Markdown tables, laid out like the paper's: per seed the components table
//! and the full model's score tables (both AuPRC_r protocols), then, over several seeds, the
//! mean and range of every cell and in how many seeds each score has the best AuPRC_r.

use super::{Ablation, COMPONENT_ROWS, ECHO, Evaluation, label_of};

fn pct(v: Option<f64>) -> String {
    v.map(|x| format!("{:.2}", 100.0 * x))
        .unwrap_or_else(|| "n/a".into())
}

fn echo_auroc(r: &Evaluation) -> Option<f64> {
    r.ood
        .iter()
        .find(|(m, _)| m == ECHO.key)
        .and_then(|(_, o)| o.auroc)
}

/// The radii actually used, by name in metres: at coarse grids they differ from the requested
/// 0.8 / 1.0 / 1.2 m (0.4 m voxels: 2, 3, 4 voxels = 0.8, 1.2, 1.6 m).
fn radii(full: &Evaluation) -> Vec<String> {
    full.ood
        .first()
        .map(|(_, o)| {
            o.auprc_r_standard
                .iter()
                .map(|(n, _)| (*n).to_owned())
                .collect()
        })
        .unwrap_or_default()
}

fn components_header() -> &'static str {
    "### Components\n\n| | IoU | mIoU | tail mIoU | EchoOOD AuROC |\n|---|---:|---:|---:|---:|\n"
}

fn scores_header(title: &str, radii: &[String], extra: &str) -> String {
    let cols: String = radii.iter().map(|n| format!(" AuPRC_r {n} m |")).collect();
    let extra_col = if extra.is_empty() {
        String::new()
    } else {
        format!(" {extra} |")
    };
    let rule = "---:|".repeat(radii.len() + 1 + usize::from(!extra.is_empty()));
    format!("\n### {title}\n\n| score |{cols} AuROC |{extra_col}\n|---|{rule}\n")
}

/// One seed's two tables (`rows`: its component rows, the full model last).
fn render_seed(s: &mut String, rows: &[Evaluation]) {
    s.push_str(components_header());
    for r in rows {
        s.push_str(&format!(
            "| {} | {} | {} | {} | {} |\n",
            r.name,
            pct(Some(r.ssc.iou)),
            pct(Some(r.ssc.miou)),
            pct(r.ssc.tail_miou),
            pct(echo_auroc(r))
        ));
    }
    let Some(full) = rows.last() else { return };
    for proto in ["standard", "released"] {
        s.push_str(&scores_header(
            &format!("Scores on {} (AuPRC_r {proto} protocol)", full.name),
            &radii(full),
            "",
        ));
        for (m, o) in &full.ood {
            let t = if proto == "standard" {
                &o.auprc_r_standard
            } else {
                &o.auprc_r_released
            };
            let cells: String = t.iter().map(|(_, v)| format!(" {} |", pct(*v))).collect();
            s.push_str(&format!("| {} |{cells} {} |\n", label_of(m), pct(o.auroc)));
        }
    }
}

/// "mean (min-max)" of percentages; "n/a" when any value is missing.
fn spread(values: &[Option<f64>]) -> String {
    let v: Option<Vec<f64>> = values.iter().copied().collect();
    match v {
        Some(v) if !v.is_empty() => {
            let mean = v.iter().sum::<f64>() / v.len() as f64;
            let (lo, hi) = v
                .iter()
                .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &x| {
                    (a.min(x), b.max(x))
                });
            format!("{:.2} ({:.2}-{:.2})", 100.0 * mean, 100.0 * lo, 100.0 * hi)
        }
        _ => "n/a".into(),
    }
}

/// The tables over the seeds: `groups` holds each seed's component rows.
fn render_over_seeds(s: &mut String, groups: &[&[Evaluation]]) {
    let n = groups.len();
    s.push_str(&format!("\n## Over the {n} seeds: mean (min-max)\n\n"));
    s.push_str(components_header());
    for (i, (name, _)) in COMPONENT_ROWS.iter().enumerate() {
        let rows: Vec<&Evaluation> = groups.iter().filter_map(|g| g.get(i)).collect();
        let col = |f: &dyn Fn(&Evaluation) -> Option<f64>| {
            spread(&rows.iter().map(|r| f(r)).collect::<Vec<_>>())
        };
        s.push_str(&format!(
            "| {name} | {} | {} | {} | {} |\n",
            col(&|r| Some(r.ssc.iou)),
            col(&|r| Some(r.ssc.miou)),
            col(&|r| r.ssc.tail_miou),
            col(&echo_auroc)
        ));
    }
    let fulls: Vec<&Evaluation> = groups.iter().filter_map(|g| g.last()).collect();
    let Some(first) = fulls.first() else { return };
    let radii = radii(first);
    let smallest = radii.first().cloned().unwrap_or_default();
    s.push_str(&scores_header(
        &format!("Scores on {} (AuPRC_r standard protocol)", first.name),
        &radii,
        &format!("best AuPRC_r {smallest} m in"),
    ));
    let at = |r: &Evaluation, key: &str, radius: &str| -> Option<f64> {
        r.ood.iter().find(|(m, _)| m == key).and_then(|(_, o)| {
            o.auprc_r_standard
                .iter()
                .find(|(n, _)| *n == radius)
                .and_then(|(_, v)| *v)
        })
    };
    for (key, _) in &first.ood {
        let cells: String = radii
            .iter()
            .map(|rad| {
                format!(
                    " {} |",
                    spread(&fulls.iter().map(|r| at(r, key, rad)).collect::<Vec<_>>())
                )
            })
            .collect();
        let auroc = spread(
            &fulls
                .iter()
                .map(|r| {
                    r.ood
                        .iter()
                        .find(|(m, _)| m == key)
                        .and_then(|(_, o)| o.auroc)
                })
                .collect::<Vec<_>>(),
        );
        // Seeds in which this score has the best AuPRC_r at the smallest radius (ties count for each).
        let wins = fulls
            .iter()
            .filter(|r| {
                let mine = at(r, key, &smallest);
                let best = r
                    .ood
                    .iter()
                    .filter_map(|(m, _)| at(r, m, &smallest))
                    .fold(f64::NEG_INFINITY, f64::max);
                mine.is_some_and(|v| v >= best)
            })
            .count();
        s.push_str(&format!(
            "| {} |{cells} {auroc} | {wins} of {n} seeds |\n",
            label_of(key)
        ));
    }
}

/// The tables in Markdown, laid out like the paper's: per seed, then over the seeds.
pub fn render(a: &Ablation) -> String {
    // Rows come seed by seed; a group is one seed's consecutive rows.
    let groups: Vec<&[Evaluation]> = a.rows.chunk_by(|x, y| x.seed == y.seed).collect();
    let seeds: Vec<String> = groups
        .iter()
        .filter_map(|g| g[0].seed)
        .map(|v| v.to_string())
        .collect();
    let seed_note = match seeds.len() {
        0 => String::new(),
        1 => format!(", seed {}", seeds[0]),
        _ => format!(", seeds {}", seeds.join(", ")),
    };
    let mut s = format!(
        "Ablations: {} training steps per row, {} test frames{seed_note}.\n\n",
        a.steps, a.test_frames
    );
    for g in &groups {
        if groups.len() > 1 {
            s.push_str(&format!(
                "## Seed {}\n\n",
                g[0].seed.map_or("?".into(), |v| v.to_string())
            ));
        }
        render_seed(&mut s, g);
        if groups.len() > 1 {
            s.push('\n');
        }
    }
    if groups.len() > 1 {
        render_over_seeds(&mut s, &groups);
    }
    s
}
