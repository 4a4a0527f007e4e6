//! `step sim serve`: the simulated model as an OpenAI-compatible chat-completions
//! endpoint, so that a real-model run — the HTTP client, its retries, the response
//! cache, the call records — can be made offline against answers that mean something.
//! It is the same truth-blind `sim` as `--model sim`: it reads only the requests, and
//! sees images through the scene index of `--scenes`.

use std::io::Write;
use std::path::PathBuf;
use std::sync::Arc;

use anyhow::{Context, Result};
use step_llm::serve::{ModelServer, ServeOptions};
use step_planner::{SimModel, SimProfile};

/// `step sim serve`.
#[derive(clap::Args, Debug, Clone)]
pub struct SimServeArgs {
    /// A dataset whose images the model can see (its scene index).
    #[arg(long)]
    pub scenes: PathBuf,
    /// Address to listen on (port 0: any free port; the URL is printed).
    #[arg(long, default_value = "127.0.0.1:8765")]
    pub addr: String,
    /// Seed of the simulated model (as `step eval --seed` / `step plan --seed`).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
}

/// Serves until Ctrl-C (or SIGTERM); returns the exit code.
pub fn run_serve(a: &SimServeArgs) -> Result<i32> {
    // The scenario is the one the dataset's dataset.json names.
    let ds = step_eval::recorded::open(&a.scenes, None)?;
    let (model, images): (Arc<dyn step_llm::ChatModel>, usize) = step_eval::with_recordings!(ds, ds => {
        let scenes = step_eval::handover::scene_index(&ds)?;
        let images = scenes.len();
        let model = SimModel::in_scenario(
            a.seed,
            SimProfile::default(),
            Arc::clone(&ds.scenario),
            Arc::new(scenes),
        );
        (Arc::new(model), images)
    });
    let id = step_llm::ChatModel::id(&*model).model;
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .context("cannot start the async runtime")?;
    runtime.block_on(async {
        let server = ModelServer::start(a.addr.as_str(), model, ServeOptions::default())
            .await
            .with_context(|| format!("cannot listen on {}", a.addr))?;
        let mut out = std::io::stdout();
        writeln!(
            out,
            "serving the simulated model `{id}` at {} ({images} images of {}); Ctrl-C to stop",
            server.base_url(),
            a.scenes.display()
        )?;
        out.flush()?;
        crate::signals::shutdown_signal().await;
        server.stop().await.context("stopping the server")?;
        Ok(0)
    })
}
