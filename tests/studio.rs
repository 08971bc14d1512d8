//! The studio end to end: `spaghetti serve` on loopback, the page in a real headless Chromium
//! driven through WebDriver. Screenshots of the run are written to
//! `target/tmp/studio-screenshots/`.

mod process;

use process::webdriver::Browser;
use process::{Daemon, http, json_of};
use serde_json::{Value, json};
use std::path::PathBuf;
use std::time::Duration;

const SECONDS_30: Duration = Duration::from_secs(30);
const JOB_TIMEOUT: Duration = Duration::from_secs(180);

fn screenshot_dir() -> PathBuf {
    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("studio-screenshots");
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn save_screenshot(browser: &Browser, name: &str) {
    std::fs::write(screenshot_dir().join(name), browser.screenshot()).unwrap();
}

/// Share of an RGBA or RGB PNG's pixels that differ from the viewer's clear colour.
fn drawn_share(png_bytes: &[u8]) -> f64 {
    let decoder = png::Decoder::new(std::io::Cursor::new(png_bytes));
    let mut reader = decoder.read_info().unwrap();
    let mut pixels = vec![0; reader.output_buffer_size().unwrap()];
    let info = reader.next_frame(&mut pixels).unwrap();
    let channels = info.color_type.samples();
    let background = [245i32, 245, 240];
    let mut drawn = 0;
    let total = (info.width * info.height) as usize;
    for p in pixels[..info.buffer_size()].chunks(channels) {
        let far = (0..3).any(|c| (i32::from(p[c]) - background[c]).abs() > 12);
        drawn += usize::from(far);
    }
    drawn as f64 / total as f64
}

fn submit(addr: &str, recipe: &str, name: &str) -> i64 {
    let body = json!({ "recipe_text": recipe, "recipe_name": name }).to_string();
    let (status, reply) = http(addr, "POST", "/jobs", &[], &body);
    assert_eq!(status, 201, "{reply}");
    json_of(&reply)["id"].as_i64().unwrap()
}

fn job_state(addr: &str, id: i64) -> String {
    let (_, reply) = http(addr, "GET", &format!("/jobs/{id}"), &[], "");
    json_of(&reply)["state"].as_str().unwrap().to_string()
}

const CHAIR_RECIPE: &str = "let chair = training_shape(3);\nsave_shape(chair, \"studio-chair\");\n\
    export_mesh(chair, \"chair\", #{ resolution: 64 });";
const LOADING_RECIPE: &str = "let chair = load_shape(\"studio-chair\");\nexport_mesh(chair, \"again\", #{ resolution: 64 });";
const SLOW_RECIPE: &str = "for i in 0..8 {\n    progress(i.to_float() / 8.0, `mesh ${i}`);\n    \
    export_mesh(training_shape(i), `m${i}`, #{ resolution: 128, preview: false });\n}";

/// A script that says whether the state badge under `selector` shows `state`.
fn state_is(selector: &str, state: &str) -> String {
    format!(
        "return document.querySelector('{selector} [data-state]')?.dataset.state === '{state}';"
    )
}

#[test]
fn the_dashboard_submits_follows_and_shows_jobs_with_their_meshes_and_lineage() {
    let dir = tempfile::tempdir().unwrap();
    let daemon = Daemon::start(&dir.path().join("data"), &["--jobs", "1"]);
    let base = format!("http://{}", daemon.addr);
    let browser = Browser::start(1280, 1000);

    // An empty queue.
    browser.goto(&format!("{base}/"));
    let table = browser.wait("#jobs tbody tr", SECONDS_30);
    assert_eq!(browser.text(&table), "No jobs match.");
    save_screenshot(&browser, "01-empty-dashboard.png");

    // Submit a recipe through the form: a bundled recipe's text, edited.
    let nav = browser.wait("[data-nav=submit]", SECONDS_30);
    browser.click(&nav);
    browser.wait_until(
        "the bundled recipe's text in the form",
        "return (document.getElementById('recipe-text')?.value ?? '').length > 0;",
        SECONDS_30,
    );
    browser.run(
        "document.getElementById('recipe-text').value = arguments[0];",
        json!([CHAIR_RECIPE]),
    );
    save_screenshot(&browser, "02-submit-form.png");
    browser.click(&browser.wait("#submit-job", SECONDS_30));
    browser.wait_until(
        "the job's page",
        "return /^#\\/jobs\\/\\d+$/.test(location.hash);",
        SECONDS_30,
    );
    let hash = browser.run("return location.hash;", json!([]));
    let first: i64 = hash.as_str().unwrap()["#/jobs/".len()..].parse().unwrap();

    // The page follows the job through its event stream until it succeeds.
    browser.wait_until(
        "the job to succeed on its page",
        &state_is(".job-header", "succeeded"),
        JOB_TIMEOUT,
    );
    assert_eq!(job_state(&daemon.addr, first), "succeeded");
    let (_, job) = http(&daemon.addr, "GET", &format!("/jobs/{first}"), &[], "");
    let job: Value = json_of(&job);
    assert_eq!(job["recipe_text"], CHAIR_RECIPE);
    assert!(
        job["recipe_name"]
            .as_str()
            .unwrap()
            .ends_with("-edited.rhai"),
        "{job}"
    );
    let recipe = browser.wait("#recipe", SECONDS_30);
    assert_eq!(browser.text(&recipe), CHAIR_RECIPE);

    // Its GLB is drawn in the viewer and its preview shown.
    browser.wait_until(
        "the GLB drawn in the viewer",
        "const c = document.querySelector('canvas[data-artifact=\"chair.glb\"]'); \
         return !!c && Number(c.dataset.triangles) > 500 && Number(c.dataset.drawn) > 0;",
        SECONDS_30,
    );
    browser.wait_until(
        "the preview image",
        "const i = document.querySelector('img.preview'); return !!i && i.naturalWidth > 0;",
        SECONDS_30,
    );
    let canvas = browser.wait("canvas[data-artifact=\"chair.glb\"]", SECONDS_30);
    let share = drawn_share(&browser.element_screenshot(&canvas));
    assert!(
        share > 0.03,
        "the viewer drew {:.1}% of its pixels",
        100.0 * share
    );
    let kinds = browser.run(
        "return [...document.querySelectorAll('#events tr[data-kind]')].map(r => r.dataset.kind);",
        json!([]),
    );
    let kinds: Vec<&str> = kinds
        .as_array()
        .unwrap()
        .iter()
        .map(|k| k.as_str().unwrap())
        .collect();
    for kind in ["state", "operation", "artifact"] {
        assert!(kinds.contains(&kind), "no {kind} event in {kinds:?}");
    }
    let lineage = browser.text(&browser.wait("#lineage", SECONDS_30));
    assert!(
        lineage.contains(&format!("job #{first}")) && lineage.contains("chair.glb"),
        "{lineage}"
    );
    save_screenshot(&browser, "03-job-page.png");

    // The dashboard shows a job submitted elsewhere as it runs, from the daemon's event feed.
    browser.goto(&format!("{base}/#/jobs"));
    browser.wait(&format!("#jobs tr[data-job=\"{first}\"]"), SECONDS_30);
    let second = submit(&daemon.addr, LOADING_RECIPE, "loading.rhai");
    browser.wait_until(
        "the second job's row to show it succeeded",
        &state_is(&format!("#jobs tr[data-job=\"{second}\"]"), "succeeded"),
        JOB_TIMEOUT,
    );
    save_screenshot(&browser, "04-dashboard.png");

    // Its lineage leads to the job that saved the shape it loaded.
    browser.goto(&format!("{base}/#/jobs/{second}"));
    let lineage = browser.wait("#lineage", SECONDS_30);
    browser.wait_until(
        "the loaded shape in the lineage",
        "return document.getElementById('lineage').textContent.includes('studio-chair');",
        SECONDS_30,
    );
    assert!(browser.text(&lineage).contains(&format!("job #{first}")));
    let link = browser
        .find(&format!("#lineage ul a[href=\"#/jobs/{first}\"]"))
        .expect("a link to the job that saved the shape");
    browser.click(&link);
    browser.wait_until(
        "the first job's page",
        &format!(
            "return location.hash === '#/jobs/{first}' && !!document.getElementById('recipe');"
        ),
        SECONDS_30,
    );

    // Cancel from the dashboard, then retry.
    let slow = submit(&daemon.addr, SLOW_RECIPE, "slow.rhai");
    browser.goto(&format!("{base}/#/jobs"));
    let cancel = browser.wait(
        &format!("#jobs tr[data-job=\"{slow}\"] [data-action=cancel]"),
        SECONDS_30,
    );
    browser.click(&cancel);
    browser.wait_until(
        "the slow job to be cancelled",
        &state_is(&format!("#jobs tr[data-job=\"{slow}\"]"), "cancelled"),
        JOB_TIMEOUT,
    );
    assert_eq!(job_state(&daemon.addr, slow), "cancelled");
    browser.click(&browser.wait(
        &format!("#jobs tr[data-job=\"{slow}\"] [data-action=retry]"),
        SECONDS_30,
    ));
    process::wait_for("the retried job to leave 'cancelled'", SECONDS_30, || {
        job_state(&daemon.addr, slow) != "cancelled"
    });
    let (status, _) = http(
        &daemon.addr,
        "POST",
        &format!("/jobs/{slow}/cancel"),
        &[],
        "",
    );
    assert_eq!(status, 200);

    // Filters and paging.
    browser.goto(&format!("{base}/#/jobs?state=succeeded&size=1"));
    browser.wait_until(
        "one succeeded job per page",
        &format!(
            "const rows = [...document.querySelectorAll('#jobs tr[data-job]')]; \
             return rows.length === 1 && rows[0].dataset.job === '{second}' && !!document.getElementById('older');"
        ),
        SECONDS_30,
    );
    browser.click(&browser.wait("#older", SECONDS_30));
    browser.wait_until(
        "the older page",
        &format!(
            "const rows = [...document.querySelectorAll('#jobs tr[data-job]')]; \
             return rows.length === 1 && rows[0].dataset.job === '{first}' && !document.getElementById('older');"
        ),
        SECONDS_30,
    );
    browser.goto(&format!("{base}/#/jobs?recipe=slow.rhai"));
    browser.wait_until(
        "only the slow recipe's job",
        &format!(
            "const rows = [...document.querySelectorAll('#jobs tr[data-job]')]; \
             return rows.length === 1 && rows[0].dataset.job === '{slow}';"
        ),
        SECONDS_30,
    );
}

#[test]
fn the_studio_is_served_without_a_token_and_its_calls_need_one() {
    let dir = tempfile::tempdir().unwrap();
    let daemon = Daemon::start(&dir.path().join("data"), &["--token", "s3cret"]);
    let (status, page) = http(&daemon.addr, "GET", "/", &[], "");
    assert_eq!(status, 200);
    assert!(page.contains("/studio/app.js"), "{page}");
    let (status, _) = http(&daemon.addr, "GET", "/studio/viewer.js", &[], "");
    assert_eq!(status, 200);
    let (status, _) = http(&daemon.addr, "GET", "/studio/nothing.js", &[], "");
    assert_eq!(status, 404);
    let (status, _) = http(&daemon.addr, "GET", "/jobs", &[], "");
    assert_eq!(status, 401);
    let (status, _) = http(
        &daemon.addr,
        "GET",
        "/jobs",
        &[("Authorization", "Bearer s3cret")],
        "",
    );
    assert_eq!(status, 200);

    // The page asks for the token, then lists the jobs with it.
    let browser = Browser::start(1100, 700);
    browser.goto(&format!("http://{}/", daemon.addr));
    let form = browser.wait("#token-form:not([hidden])", SECONDS_30);
    let input = browser.wait("#token", SECONDS_30);
    browser.run(
        "arguments[0].value = 's3cret';",
        json!([Browser::arg(&input)]),
    );
    browser.run(
        "arguments[0].requestSubmit();",
        json!([Browser::arg(&form)]),
    );
    let row = browser.wait("#jobs tbody tr", SECONDS_30);
    assert_eq!(browser.text(&row), "No jobs match.");
}
