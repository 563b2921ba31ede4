//! `proood model info`: parameters and FLOPs per frame of each part of a model size, laid out
//! like the paper's efficiency table.

use anyhow::Result;
use proood_model::ModelConfig;

/// Arguments of `proood model`.
#[derive(Debug, clap::Args)]
pub struct ModelArgs {
    #[command(subcommand)]
    command: ModelCommand,
}

#[derive(Debug, clap::Subcommand)]
enum ModelCommand {
    /// Parameters and FLOPs per frame of each part.
    Info {
        /// A preset (tiny, sgn) or a model config file (.toml).
        #[arg(long, default_value = "tiny")]
        config: String,
        /// Camera image WIDTHxHEIGHT the FLOPs are counted for.
        #[arg(long, default_value = "1226x370")]
        image: String,
        /// Print the model config as TOML (a file for `proood train --config`) instead.
        #[arg(long)]
        toml: bool,
    },
}

/// Prints the summary.
pub fn run(args: ModelArgs) -> Result<()> {
    match args.command {
        ModelCommand::Info { config, image, toml } => {
            let c = ModelConfig::preset_or_file(&config)?;
            if toml {
                print!("{}", c.to_toml());
                return Ok(());
            }
            let (w, h) = super::synth::parse_image(&image)?;
            let s = c.summary([i64::from(h), i64::from(w)]);
            println!("model `{}`: label grid {:?}, feature grid {:?}, {} channels, image {w}x{h}\n", c.name, c.label_grid, c.feature_grid, c.feat_channels);
            print!("{}", s.to_markdown());
        }
    }
    Ok(())
}
