//! The live view in a browser: rerun's own web viewer (HTML, JS and Wasm built into the
//! binary by the SDK's `web_viewer` feature; nothing is downloaded at run time) served beside
//! a gRPC server that holds the recording, so a page opened late still gets the run.

use rerun::RecordingStream;
use rerun::web_viewer::WebViewerConfig;

use crate::{ViewerError, rr};

/// How much of the run the gRPC server keeps for pages that open late.
const HISTORY: &str = "512MiB";

/// The served page; the page server stops when this is dropped.
pub struct Page {
    /// rerun's page server (its type is not exported), kept for the life of the view.
    _server: Box<dyn std::any::Any>,
    pub url: String,
}

/// The address a browser uses for `bind`: this machine's name for every interface.
fn host_for(bind: &str) -> String {
    match bind {
        "127.0.0.1" | "localhost" | "::1" => "localhost".into(),
        "0.0.0.0" | "::" => std::fs::read_to_string("/proc/sys/kernel/hostname")
            .map(|h| h.trim().to_string())
            .unwrap_or_else(|_| "localhost".into()),
        other => other.into(),
    }
}

/// The URL of the page that shows the recording of the gRPC server on `grpc_port`.
pub fn page_url(bind: &str, web_port: u16, grpc_port: u16) -> String {
    let host = host_for(bind);
    format!("http://{host}:{web_port}/?url=rerun%2Bhttp://{host}:{grpc_port}/proxy")
}

/// Starts the gRPC server and the page server; the recording goes to the former.
pub fn serve(
    builder: rerun::RecordingStreamBuilder,
    bind: &str,
    web_port: u16,
    grpc_port: u16,
) -> Result<(RecordingStream, Page), ViewerError> {
    let loopback = matches!(bind, "127.0.0.1" | "localhost" | "::1");
    let options = rerun::ServerOptions {
        memory_limit: rerun::MemoryLimit::parse(HISTORY).map_err(rr)?,
        // A page served from another host name than localhost reads the data from there too.
        cors_allowed_origins: if loopback {
            Vec::new()
        } else {
            vec![format!("http://*:{web_port}")]
        },
        ..Default::default()
    };
    let rec = builder
        .serve_grpc_opts(bind, grpc_port, options)
        .map_err(|e| ViewerError::Rerun(format!("gRPC server on {bind}:{grpc_port}: {e}")))?;
    let url = page_url(bind, web_port, grpc_port);
    let server = rerun::serve_web_viewer(WebViewerConfig {
        bind_ip: bind.to_string(),
        web_port: web_port.into(),
        connect_to: vec![format!("rerun+http://{}:{grpc_port}/proxy", host_for(bind))],
        open_browser: false,
        ..Default::default()
    })
    .map_err(|e| ViewerError::Rerun(format!("web viewer on {bind}:{web_port}: {e}")))?;
    println!("viewer: the live view is at {url}");
    Ok((
        rec,
        Page {
            _server: Box::new(server),
            url,
        },
    ))
}
