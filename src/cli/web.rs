//! `--web` of `fly`, `demo` and `sitl`, and `quadapt view RUN_DIR`: the
//! read-only web view (see `crate::web`).

use crate::web::{replay, FeedDisplay, LiveFeed, LiveSample, WebInfo, WebOptions, WebServer, WebSource};
use anyhow::Context;
use std::net::SocketAddr;
use std::path::PathBuf;
use std::time::Duration;

/// The web-view options shared by `fly`, `demo` and `sitl`.
#[derive(Debug, Clone, Default, clap::Args)]
pub struct WebArgs {
    /// Serve the live web view on ADDR, e.g. 127.0.0.1:8080 (port 0: any
    /// free one; the address is printed as `web view: http://...`). Loopback
    /// only unless --web-allow-remote.
    #[arg(long, value_name = "ADDR")]
    pub web: Option<SocketAddr>,
    /// Allow --web on an address other than loopback (the page is
    /// read-only, but anyone who reaches it can read the flight).
    #[arg(long, requires = "web")]
    pub web_allow_remote: bool,
    /// An xi to draw beside xi_hat in the web view (identify's
    /// identified.json, or an xi.json).
    #[arg(long, value_name = "FILE", requires = "web")]
    pub web_xi: Option<PathBuf>,
}

impl WebArgs {
    fn options(&self) -> Option<WebOptions> {
        self.web.map(|bind| WebOptions {
            bind,
            allow_remote: self.web_allow_remote,
        })
    }

    /// Refuse a bad `--web` before anything else starts.
    pub fn check(&self) -> anyhow::Result<()> {
        if let Some(o) = self.options() {
            o.check()?;
        }
        Ok(())
    }

    /// The `--web-xi` file's xi, if given.
    pub fn xi_identified(&self) -> anyhow::Result<Option<[f64; 8]>> {
        self.web_xi
            .as_ref()
            .map(|p| crate::bridge::read_xi(p).with_context(|| format!("--web-xi {}", p.display())))
            .transpose()
    }

    /// Start the view when `--web` was given and say where it is.
    pub fn start(&self, mut info: WebInfo, source: WebSource) -> anyhow::Result<Option<WebServer>> {
        let Some(opts) = self.options() else {
            return Ok(None);
        };
        if info.xi_identified.is_none() {
            info.xi_identified = self.xi_identified()?;
        }
        let server = WebServer::start(&opts, info, source)?;
        eprintln!("web view: {}", server.url());
        Ok(Some(server))
    }

    /// The live view of a bridge's flight.
    pub fn start_for_bridge(
        &self,
        bridge: &crate::bridge::Bridge,
        title: String,
        xi_true: Option<[f64; 8]>,
        duration_s: f64,
    ) -> anyhow::Result<Option<WebServer>> {
        if self.options().is_none() {
            return Ok(None);
        }
        let feed = LiveFeed::new();
        if !bridge.show_on(std::sync::Arc::new(FeedDisplay::new(feed.clone()))) {
            anyhow::bail!("--web: this flight is already shown on another view");
        }
        self.start(
            WebInfo {
                mode: "live",
                title,
                source: "bridge".into(),
                xi_true,
                xi_identified: None,
                duration_s: Some(duration_s),
            },
            WebSource::Live(feed),
        )
    }
}

/// Publish a SITL vehicle's truth (pose, true xi, mode) at the feed's rate,
/// forever; with no feed, wait forever. Run it beside the SITL's own wait.
pub async fn publish_truth(handle: &crate::sitl::SitlHandle, feed: Option<LiveFeed>) {
    let Some(feed) = feed else {
        return std::future::pending().await;
    };
    let mut every = tokio::time::interval(Duration::from_secs_f64(1.0 / crate::web::feed::PUBLISH_HZ));
    every.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    loop {
        every.tick().await;
        let truth = handle.truth();
        feed.publish(LiveSample {
            t: handle.stats().sim_time_s,
            pose: truth.pose.into(),
            reference: None,
            e: None,
            xi_hat: None,
            xi_true: Some(handle.true_xi().into()),
            truth: None,
            e_true: None,
        });
        let armed = if handle.armed() { "armed" } else { "disarmed" };
        feed.set_phase(&format!("{} {armed}", handle.flight_mode()));
    }
}

#[derive(Debug, clap::Args)]
pub struct ViewArgs {
    /// A finished run directory (or its log.csv).
    pub run_dir: PathBuf,
    /// Where to serve the page (port 0: any free one).
    #[arg(long, value_name = "ADDR", default_value = "127.0.0.1:8080")]
    pub web: SocketAddr,
    /// Allow an address other than loopback.
    #[arg(long)]
    pub web_allow_remote: bool,
    /// Stop after this many seconds (default: until interrupted).
    #[arg(long)]
    pub duration: Option<f64>,
}

/// `quadapt view RUN_DIR`: the page over a finished run until Ctrl-C.
pub fn view(a: ViewArgs) -> anyhow::Result<()> {
    let opts = WebOptions {
        bind: a.web,
        allow_remote: a.web_allow_remote,
    };
    opts.check()?;
    let run_for = match a.duration {
        None => None,
        Some(d) => Some(
            crate::config::duration_in("--duration", d, 0.001, crate::config::limits::MAX_DURATION_S)
                .map_err(|e| anyhow::anyhow!("{} {}: {}", e.key, e.value, e.reason))?,
        ),
    };
    let (info, delta) = replay::load(&a.run_dir)?;
    let samples = delta.samples.len();
    let body = serde_json::to_string(&delta).context("serialize the run")?;
    let server = WebServer::start(&opts, info, WebSource::Replay(std::sync::Arc::new(body)))?;
    eprintln!("web view: {} ({samples} samples of {})", server.url(), a.run_dir.display());
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .context("cannot start the tokio runtime")?;
    rt.block_on(async {
        match run_for {
            Some(d) => tokio::select! {
                _ = tokio::time::sleep(d) => Ok(()),
                r = tokio::signal::ctrl_c() => r,
            },
            None => tokio::signal::ctrl_c().await,
        }
    })
    .context("waiting for Ctrl-C")?;
    drop(server);
    Ok(())
}
