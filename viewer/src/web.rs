//! The live view in a browser: rerun's own web viewer (its HTML, JS and Wasm, which the
//! `re_web_viewer_server` crate carries and embeds in the binary; nothing is downloaded at
//! run time) served beside a gRPC server that holds the recording, so a page opened late
//! still gets the run. The page server is this module's own (tiny_http, as rerun's is) so
//! that the plain address opens the rig's view rather than rerun's welcome screen.

use rerun::RecordingStream;
use std::str::FromStr;

use crate::{ViewerError, rr};

/// How much of the run the gRPC server keeps for pages that open late.
const HISTORY: &str = "512MiB";

/// The served page; the page server stops when this is dropped.
pub struct Page {
    server: std::sync::Arc<tiny_http::Server>,
    thread: Option<std::thread::JoinHandle<()>>,
    pub url: String,
}

impl Drop for Page {
    fn drop(&mut self) {
        self.server.unblock();
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

fn is_loopback(bind: &str) -> bool {
    matches!(bind, "127.0.0.1" | "localhost" | "::1")
}

/// The address a browser uses for `bind`: this machine's name for every interface.
fn host_for(bind: &str) -> String {
    match bind {
        b if is_loopback(b) => "localhost".into(),
        "0.0.0.0" | "::" => std::fs::read_to_string("/proc/sys/kernel/hostname")
            .map(|h| h.trim().to_string())
            .unwrap_or_else(|_| "localhost".into()),
        other => other.into(),
    }
}

/// The page's address as `eha` prints it: the plain address redirects to the view.
pub fn page_url(bind: &str, web_port: u16) -> String {
    format!("http://{}:{web_port}/", host_for(bind))
}

/// rerun's viewer page connected to the gRPC server on `grpc_port` of `host`.
fn view_path(host: &str, grpc_port: u16) -> String {
    format!("/?url=rerun%2Bhttp://{host}:{grpc_port}/proxy")
}

/// Starts the gRPC server and the page server; the recording goes to the former.
pub fn serve(
    builder: rerun::RecordingStreamBuilder,
    bind: &str,
    web_port: u16,
    grpc_port: u16,
) -> Result<(RecordingStream, Page), ViewerError> {
    let options = rerun::ServerOptions {
        memory_limit: rerun::MemoryLimit::parse(HISTORY).map_err(rr)?,
        // A page served from another host name than localhost reads the data from there too.
        cors_allowed_origins: if is_loopback(bind) {
            Vec::new()
        } else {
            vec![format!("http://*:{web_port}")]
        },
        ..Default::default()
    };
    let rec = builder
        .serve_grpc_opts(bind, grpc_port, options)
        .map_err(|e| ViewerError::Rerun(format!("gRPC server on {bind}:{grpc_port}: {e}")))?;
    let page = serve_page(bind, web_port, grpc_port)?;
    println!("viewer: the live view is at {}", page.url);
    Ok((rec, page))
}

/// rerun's page (its assets as the SDK embeds them), with `/` sent on to the view of this
/// rig's gRPC server at the host name the browser used: a colleague opens
/// `http://HOST:PORT` and sees the run.
fn serve_page(bind: &str, web_port: u16, grpc_port: u16) -> Result<Page, ViewerError> {
    let assets = re_web_viewer_server::WebViewerData::load(None).map_err(rr)?;
    let server = tiny_http::Server::http(format!("{bind}:{web_port}"))
        .map_err(|e| ViewerError::Rerun(format!("web viewer on {bind}:{web_port}: {e}")))?;
    let server = std::sync::Arc::new(server);
    let thread = {
        let server = server.clone();
        std::thread::Builder::new()
            .name("web-viewer-page".into())
            .spawn(move || {
                for request in server.incoming_requests() {
                    if let Err(e) = respond(&assets, request, grpc_port) {
                        tracing::debug!("web viewer page: {e}");
                    }
                }
            })
            .map_err(rr)?
    };
    Ok(Page {
        server,
        thread: Some(thread),
        url: page_url(bind, web_port),
    })
}

fn respond(
    assets: &re_web_viewer_server::WebViewerData,
    request: tiny_http::Request,
    grpc_port: u16,
) -> std::io::Result<()> {
    let url = request.url().to_string();
    let (path, query) = url.split_once('?').unwrap_or((&url, ""));
    // Of this file's text, or of a request's Host, which tiny_http took only in ASCII.
    let header = |h: &str| tiny_http::Header::from_str(h).expect("an ASCII header");
    if path == "/" && !query.contains("url=") {
        // The gRPC server is on the machine the browser reached, under the name it used.
        let host = request
            .headers()
            .iter()
            .find(|h| h.field.equiv("Host"))
            .map(|h| {
                h.value
                    .as_str()
                    .rsplit_once(':')
                    .map_or(h.value.as_str(), |(n, _)| n)
            })
            .unwrap_or("localhost")
            .to_string();
        let location = format!("Location: {}", view_path(&host, grpc_port));
        let response = tiny_http::Response::empty(302).with_header(header(&location));
        return request.respond(response);
    }
    let (mime, bytes): (&str, &[u8]) = match path {
        "/" | "/index.html" => ("text/html", assets.index_html()),
        "/favicon.ico" => ("image/x-icon", assets.favicon()),
        "/apple-touch-icon.png" => ("image/png", assets.apple_touch_icon()),
        "/sw.js" => ("text/javascript", assets.sw_js()),
        "/re_viewer.js" => ("text/javascript", assets.viewer_js()),
        "/re_viewer_bg.wasm" => ("application/wasm", assets.viewer_wasm()),
        "/signed-in" => ("text/html", assets.signed_in_html()),
        "/signed-out" => ("text/html", assets.signed_out_html()),
        _ => return request.respond(tiny_http::Response::empty(404)),
    };
    // The page's loader shows its progress from this header (the Wasm goes out chunked).
    let response = tiny_http::Response::from_data(bytes)
        .with_header(header(&format!("Content-Type: {mime}")))
        .with_header(header(&format!("rerun-final-length: {}", bytes.len())));
    request.respond(response)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::io::{Read, Write};

    fn get(port: u16, host: &[u8]) -> String {
        let mut s = std::net::TcpStream::connect(("127.0.0.1", port)).unwrap();
        s.write_all(b"GET / HTTP/1.1\r\nConnection: close\r\nHost: ")
            .unwrap();
        s.write_all(host).unwrap();
        s.write_all(b"\r\n\r\n").unwrap();
        let mut out = Vec::new();
        s.read_to_end(&mut out).unwrap();
        String::from_utf8_lossy(&out).into_owned()
    }

    /// The plain address goes on to the view at the name the browser used; a request with a
    /// name that is not ASCII gets no view, and the page server serves on.
    #[test]
    fn the_plain_address_leads_to_the_view_and_a_foreign_host_name_does_not_stop_the_server() {
        let port = std::net::TcpListener::bind("127.0.0.1:0")
            .unwrap()
            .local_addr()
            .unwrap()
            .port();
        let _page = serve_page("127.0.0.1", port, 9877).unwrap();
        let bad = get(port, "lab-pc-\u{fc}:80".as_bytes());
        assert!(!bad.contains("Location"), "{bad}");
        let good = get(port, b"lab-pc:9090");
        assert!(good.starts_with("HTTP/1.1 302"), "{good}");
        assert!(
            good.contains("Location: /?url=rerun%2Bhttp://lab-pc:9877/proxy"),
            "{good}"
        );
    }
}
