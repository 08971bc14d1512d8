//! The studio: a browser front end served by the daemon, its files (`studio/` in the source
//! tree: HTML, CSS and ES modules, no third-party code and no build step) embedded in the
//! binary, so an installed daemon serves it from any folder and offline.
//!
//! The pages hold no data and need no token; everything they show comes from the API, which
//! they call with the token the user gives them (kept for the tab's session only).

use axum::Router;
use axum::extract::Path as UrlPath;
use axum::http::{StatusCode, header};
use axum::response::{IntoResponse, Response};
use axum::routing::get;

/// One embedded file: its name under `/studio/`, media type and bytes.
struct Asset {
    name: &'static str,
    media_type: &'static str,
    bytes: &'static [u8],
}

macro_rules! asset {
    ($name:literal, $media_type:literal) => {
        Asset {
            name: $name,
            media_type: $media_type,
            bytes: include_bytes!(concat!("../../studio/", $name)),
        }
    };
}

const ASSETS: &[Asset] = &[
    asset!("index.html", "text/html; charset=utf-8"),
    asset!("studio.css", "text/css; charset=utf-8"),
    asset!("api.js", "text/javascript; charset=utf-8"),
    asset!("app.js", "text/javascript; charset=utf-8"),
    asset!("dom.js", "text/javascript; charset=utf-8"),
    asset!("jobs.js", "text/javascript; charset=utf-8"),
    asset!("library.js", "text/javascript; charset=utf-8"),
    asset!("editor.js", "text/javascript; charset=utf-8"),
    asset!("viewer.js", "text/javascript; charset=utf-8"),
    asset!("glb.js", "text/javascript; charset=utf-8"),
];

/// Scripts, styles and connections from the daemon only; images also from `blob:` URLs (the
/// previews are fetched with the token, then shown).
const CONTENT_SECURITY_POLICY: &str = "default-src 'self'; img-src 'self' blob:; \
     connect-src 'self'; object-src 'none'; base-uri 'none'; frame-ancestors 'none'";

/// The routes: `/` is the studio's page, `/studio/{file}` its files.
pub fn routes<S: Clone + Send + Sync + 'static>() -> Router<S> {
    Router::new()
        .route("/", get(async || asset("index.html")))
        .route(
            "/studio/{name}",
            get(async |UrlPath(name): UrlPath<String>| asset(&name)),
        )
}

fn asset(name: &str) -> Response {
    let Some(a) = ASSETS.iter().find(|a| a.name == name) else {
        return (StatusCode::NOT_FOUND, format!("no studio file '{name}'")).into_response();
    };
    (
        [
            (header::CONTENT_TYPE, a.media_type),
            (header::CACHE_CONTROL, "no-cache"),
            (header::X_CONTENT_TYPE_OPTIONS, "nosniff"),
            (header::CONTENT_SECURITY_POLICY, CONTENT_SECURITY_POLICY),
        ],
        a.bytes,
    )
        .into_response()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every module a page imports is one the daemon serves.
    #[test]
    fn every_import_is_served() {
        for a in ASSETS {
            let text = std::str::from_utf8(a.bytes).unwrap();
            for quote in ["from './", "src=\"/studio/", "href=\"/studio/"] {
                for (at, _) in text.match_indices(quote) {
                    let rest = &text[at + quote.len()..];
                    let name = &rest[..rest.find(['\'', '"']).unwrap()];
                    assert!(
                        ASSETS.iter().any(|b| b.name == name),
                        "{} refers to '{name}', which is not embedded",
                        a.name
                    );
                }
            }
        }
    }

    /// The viewer colours parts as the daemon's meshes and previews do.
    #[test]
    fn the_viewer_s_part_colours_are_the_daemon_s() {
        let viewer = ASSETS.iter().find(|a| a.name == "viewer.js").unwrap();
        let text = std::str::from_utf8(viewer.bytes).unwrap();
        let start = text.find("PART_COLORS = [").unwrap() + "PART_COLORS = [".len();
        let list = &text[start..start + text[start..].find("];").unwrap()];
        let numbers: Vec<f32> = list
            .split(|c: char| !(c.is_ascii_digit() || c == '.'))
            .filter(|n| !n.is_empty())
            .map(|n| n.parse().unwrap())
            .collect();
        let expected: Vec<f32> = (0..16).flat_map(crate::geometry::part_color).collect();
        assert_eq!(numbers, expected);
    }
}
