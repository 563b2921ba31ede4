//! `proood datasets`: the built-in dataset descriptors.

use anyhow::Result;
use proood_formats::dataset::{BUILTIN, Dataset};

/// Arguments of `proood datasets`.
#[derive(Debug, clap::Args)]
pub struct DatasetsArgs {
    /// Show this dataset (a built-in name or a descriptor .toml) in full.
    name: Option<String>,
}

/// Lists the descriptors or prints one.
pub fn run(args: DatasetsArgs) -> Result<()> {
    match args.name {
        None => {
            for (name, _) in BUILTIN {
                let d = Dataset::builtin(name)?;
                println!(
                    "{:<15} {:>2} classes, {} tail  {}",
                    name,
                    d.num_classes(),
                    d.tail_ids().len(),
                    d.description
                );
            }
        }
        Some(name) => {
            let d = Dataset::by_name_or_path(&name)?;
            println!("{}: {}", d.name, d.description);
            println!(
                "grid {} x {} m from {:?}",
                d.grid.dims_string(),
                d.grid.voxel_size,
                d.grid.origin
            );
            if let Some(o) = &d.ood {
                println!(
                    "OOD id {} (AuROC positives {}..={})",
                    o.id, o.positive_range[0], o.positive_range[1]
                );
            }
            println!("ground-truth ids: {}", d.gt_ids_text());
            println!(
                "{:>3}  {:<16} {:>6}  {:>7}  tail",
                "id", "class", "raw", "rgb"
            );
            for c in &d.classes {
                let rgb = d.class_rgb(c.id);
                println!(
                    "{:>3}  {:<16} {:>6}  #{:02x}{:02x}{:02x}  {}",
                    c.id,
                    c.name,
                    d.train_to_raw(c.id),
                    rgb[0],
                    rgb[1],
                    rgb[2],
                    if c.tail { "yes" } else { "" }
                );
            }
        }
    }
    Ok(())
}
