//! The studio end to end: `spaghetti serve` on loopback, the page in a real headless Chromium
//! driven through WebDriver. Screenshots of the run are written to
//! `target/tmp/studio-screenshots/`.

mod process;

use process::webdriver::Browser;
use process::{Daemon, http, http_bytes, json_of, wait_for};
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
/// Long enough (64 meshes) that a cancel from the page always lands while it runs: with 8,
/// a quiet machine could finish it between the button's appearing and the click.
const SLOW_RECIPE: &str = "for i in 0..64 {\n    progress(i.to_float() / 64.0, `mesh ${i}`);\n    \
    export_mesh(training_shape(i % 16), `m${i}`, #{ resolution: 128, preview: false });\n}";

/// A script that says whether the state badge under `selector` shows `state`.
fn state_is(selector: &str, state: &str) -> String {
    format!(
        "return document.querySelector('{selector} [data-state]')?.dataset.state === '{state}';"
    )
}

/// A daemon on a fresh store, its address as a URL, and a browser of `width` x `height`.
fn studio(width: u32, height: u32) -> (tempfile::TempDir, Daemon, String, Browser) {
    let dir = tempfile::tempdir().unwrap();
    let daemon = Daemon::start(&dir.path().join("data"), &["--jobs", "1"]);
    let base = format!("http://{}", daemon.addr);
    (dir, daemon, base, Browser::start(width, height))
}

#[test]
fn the_dashboard_submits_follows_and_shows_jobs_with_their_meshes_and_lineage() {
    let (_dir, daemon, base, browser) = studio(1280, 1000);

    // An empty queue.
    browser.goto(&format!("{base}/"));
    assert_eq!(browser.text("#jobs tbody tr", SECONDS_30), "No jobs match.");
    save_screenshot(&browser, "01-empty-dashboard.png");

    // Submit a recipe through the form: a bundled recipe's text, edited.
    browser.click_on("[data-nav=submit]", SECONDS_30);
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
    browser.click_on("#submit-job", SECONDS_30);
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
    assert_eq!(browser.text("#recipe", SECONDS_30), CHAIR_RECIPE);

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
    let lineage = browser.text("#lineage", SECONDS_30);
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
    browser.wait_until(
        "the loaded shape in the lineage",
        "return (document.getElementById('lineage')?.textContent ?? '').includes('studio-chair');",
        SECONDS_30,
    );
    assert!(
        browser
            .text("#lineage", SECONDS_30)
            .contains(&format!("job #{first}"))
    );
    browser.click_on(
        &format!("#lineage ul a[href=\"#/jobs/{first}\"]"),
        SECONDS_30,
    );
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
    browser.click_on(
        &format!("#jobs tr[data-job=\"{slow}\"] [data-action=cancel]"),
        SECONDS_30,
    );
    browser.wait_until(
        "the slow job to be cancelled",
        &state_is(&format!("#jobs tr[data-job=\"{slow}\"]"), "cancelled"),
        JOB_TIMEOUT,
    );
    assert_eq!(job_state(&daemon.addr, slow), "cancelled");
    browser.click_on(
        &format!("#jobs tr[data-job=\"{slow}\"] [data-action=retry]"),
        SECONDS_30,
    );
    wait_for("the retried job to leave 'cancelled'", SECONDS_30, || {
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
    browser.click_on("#older", SECONDS_30);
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
    assert_eq!(browser.text("#jobs tbody tr", SECONDS_30), "No jobs match.");
}

fn wait_succeeded(addr: &str, id: i64) {
    wait_for(&format!("job {id} to succeed"), JOB_TIMEOUT, || {
        let state = job_state(addr, id);
        assert!(
            state != "failed" && state != "cancelled",
            "job {id} is {state}"
        );
        state == "succeeded"
    });
}

fn post(addr: &str, path: &str, body: &Value) -> (u16, String, Vec<u8>) {
    http_bytes(addr, "POST", path, &[], body.to_string().as_bytes())
}

/// What the editor previews is what "Keep" makes: the same generated recipe, the same bytes.
#[test]
fn a_kept_edit_is_the_previewed_one_and_bad_edits_name_themselves() {
    let dir = tempfile::tempdir().unwrap();
    let daemon = Daemon::start(&dir.path().join("data"), &["--jobs", "1"]);
    let addr = &daemon.addr;
    let edits = json!([
        { "op": "translate", "parts": [0], "offset": [0.0, 0.05, 0.0], "mirror": true },
        { "op": "replace", "parts": [1], "donor": { "training": 5 }, "donor_parts": [1, 2] },
        { "op": "scale", "parts": [2], "factors": [1.0, 1.2, 1.0] },
    ]);
    let list = json!({ "base": { "training": 3 }, "edits": edits, "resolution": 64 });
    let (status, head, previewed) = post(addr, "/studio/preview", &list);
    assert_eq!(status, 200, "{}", String::from_utf8_lossy(&previewed));
    assert!(head.contains("content-type: model/gltf-binary"), "{head}");
    assert_eq!(&previewed[..4], b"glTF");
    let parts_line = head
        .lines()
        .find_map(|l| l.strip_prefix("x-spaghetti-parts: "))
        .expect("the parts header");
    let parts: Value = serde_json::from_str(parts_line).unwrap();
    assert_eq!(parts.as_array().unwrap().len(), 16 - 1 + 2);
    assert!(parts[0]["center"].as_array().unwrap().len() == 3, "{parts}");

    let mut keep = list.clone();
    keep["save_as"] = json!("studio-kept");
    let (status, _, reply) = post(addr, "/studio/keep", &keep);
    assert_eq!(status, 201, "{}", String::from_utf8_lossy(&reply));
    let job: Value = serde_json::from_slice(&reply).unwrap();
    let id = job["id"].as_i64().unwrap();
    assert_eq!(job["recipe_name"], "studio-edit.rhai");
    let recipe = job["recipe_text"].as_str().unwrap();
    assert!(
        recipe.contains("shape = shape.replace([1], training_shape(5), [1, 2]);")
            && recipe.contains("save_shape(shape, \"studio-kept\");"),
        "{recipe}"
    );
    wait_succeeded(addr, id);
    let (status, _, kept) = http_bytes(
        addr,
        "GET",
        &format!("/jobs/{id}/artifacts/edited.glb"),
        &[],
        b"",
    );
    assert_eq!(status, 200);
    assert!(kept == previewed, "the kept mesh differs from the preview");

    // The kept shape is in the library, with a thumbnail, and can be edited further.
    let (_, saved) = http(addr, "GET", "/shapes/saved", &[], "");
    let saved = json_of(&saved);
    assert_eq!(saved[0]["name"], "studio-kept", "{saved}");
    assert_eq!(saved[0]["job_id"], id);
    for shape in [json!({ "saved": "studio-kept" }), json!({ "training": 3 })] {
        let (status, head, png) = post(addr, "/studio/thumbnail", &json!({ "shape": shape }));
        assert_eq!(status, 200, "{}", String::from_utf8_lossy(&png));
        assert!(head.contains("content-type: image/png"));
        assert_eq!(&png[1..4], b"PNG");
    }
    let (status, _, _) = post(
        addr,
        "/studio/preview",
        &json!({ "base": { "saved": "studio-kept" } }),
    );
    assert_eq!(status, 200);
    let (_, training) = http(addr, "GET", "/shapes/training?offset=2&limit=3", &[], "");
    let training = json_of(&training);
    assert_eq!(training["shapes"].as_array().unwrap().len(), 3);
    assert_eq!(training["shapes"][0]["index"], 2);
    assert!(training["total"].as_u64().unwrap() >= 5);

    // Bad edits are refused with the edit they are, and no job is made of them.
    let refused = |body: Value, path: &str| {
        let (status, _, reply) = post(addr, path, &body);
        assert_eq!(status, 400, "{}", String::from_utf8_lossy(&reply));
        serde_json::from_slice::<Value>(&reply).unwrap()
    };
    let out_of_range = json!({ "base": { "training": 3 }, "edits": [
        { "op": "remove", "parts": [2] },
        { "op": "translate", "parts": [99], "offset": [0.1, 0.0, 0.0] },
    ] });
    let e = refused(out_of_range.clone(), "/studio/preview");
    assert_eq!(e["edit"], 1, "{e}");
    assert!(
        e["error"]
            .as_str()
            .unwrap()
            .starts_with("edit 1 (translate): "),
        "{e}"
    );
    let not_last = json!({ "base": { "training": 3 }, "edits": [
        { "op": "interpolate", "target": { "training": 4 }, "alpha": 0.5, "parts": null },
        { "op": "remove", "parts": [2] },
    ] });
    let e = refused(not_last.clone(), "/studio/keep");
    assert_eq!(e["edit"], 0, "{e}");
    let e = refused(
        json!({ "base": { "saved": "nobody saved this" } }),
        "/studio/preview",
    );
    assert!(
        e["error"].as_str().unwrap().contains("nobody saved this"),
        "{e}"
    );
    let (status, _, _) = post(
        addr,
        "/studio/thumbnail",
        &json!({ "shape": { "saved": "nope" } }),
    );
    assert_eq!(status, 404);
    let (status, _, _) = post(
        addr,
        "/studio/preview",
        &json!({ "base": { "training": 3 }, "edits": [{ "op": "explode" }] }),
    );
    assert_eq!(status, 400);
    let (_, jobs) = http(addr, "GET", "/jobs", &[], "");
    assert_eq!(
        json_of(&jobs).as_array().unwrap().len(),
        1,
        "only the kept edit became a job"
    );
    // Nothing of the previews stays behind.
    let scratch = dir.path().join("data/studio");
    let left: Vec<_> = std::fs::read_dir(&scratch)
        .map(|d| d.flatten().collect())
        .unwrap_or_default();
    assert!(left.is_empty(), "{left:?}");
}

/// The mean position of the vertices of `part` in the editor's mesh.
const PART_MEAN: &str = "const v = document.getElementById('editor-canvas').viewer; \
    const m = v.mesh; const s = [0, 0, 0]; let n = 0; \
    for (let i = 0; i < m.parts.length; i++) if (m.parts[i] === arguments[0]) { \
      for (let k = 0; k < 3; k++) s[k] += m.positions[3 * i + k]; n++; } \
    return n ? s.map(x => x / n) : null;";

/// Clicks `button` of the editor and waits until its list holds `edits` edits and it has
/// shown `decodes` more meshes, the last at 256^3 (a new edit shows a coarse mesh, then the
/// fine one).
fn click_and_wait_for_decodes(browser: &Browser, button: &str, edits: usize, decodes: i64) {
    let shown = "return Number(document.getElementById('editor-canvas').dataset.version);";
    let before = browser.run(shown, json!([])).as_i64().unwrap();
    browser.click_on(button, SECONDS_30);
    browser.wait_until(
        &format!("{button}'s edit decoded at 256^3"),
        &format!(
            "const c = document.getElementById('editor-canvas'); \
             return document.querySelectorAll('#edit-list li[data-edit]').length === {edits} \
               && Number(c.dataset.version) >= {before} + {decodes} && c.dataset.resolution === '256';"
        ),
        JOB_TIMEOUT,
    );
}

#[test]
fn the_editor_picks_a_part_moves_it_and_keeps_the_edit_as_a_job() {
    let (_dir, daemon, base, browser) = studio(1400, 1000);

    // The library, with thumbnails drawn by the daemon.
    browser.goto(&format!("{base}/#/shapes"));
    browser.wait_until(
        "the thumbnail of training shape 3",
        "const i = document.querySelector('#training-shapes [data-shape=\"training:3\"] img'); \
         return !!i && i.complete && i.naturalWidth > 0;",
        JOB_TIMEOUT,
    );
    save_screenshot(&browser, "05-library.png");
    browser.click_on(
        "#training-shapes figure[data-shape=\"training:3\"]",
        SECONDS_30,
    );
    browser.wait_until(
        "the editor's full decode",
        "const c = document.getElementById('editor-canvas'); return c?.dataset.resolution === '256';",
        JOB_TIMEOUT,
    );

    // Click the middle of the canvas: the part there is selected, in the list too.
    let canvas = browser.wait("#editor-canvas", SECONDS_30);
    let under = browser.run(
        "const c = document.getElementById('editor-canvas'); \
         return c.viewer.pick([c.clientWidth / 2, c.clientHeight / 2]);",
        json!([]),
    );
    let part = under.as_i64().unwrap();
    assert!(part >= 0, "no part at the centre of the canvas");
    browser.click_at(&canvas, 0, 0);
    browser.wait_until(
        "the clicked part selected",
        &format!(
            "return [...document.querySelectorAll('#part-list .part.selected')].map(b => b.dataset.part).join() === '{part}';"
        ),
        SECONDS_30,
    );
    assert!(
        browser
            .text("#selection", SECONDS_30)
            .starts_with(&format!("Selected: {part}"))
    );
    save_screenshot(&browser, "06-editor-selected.png");

    // Move it up with the numeric fields: the part's surface follows.
    let before = browser.run(PART_MEAN, json!([part]));
    browser.run(
        "document.getElementById('move-y').value = '0.1';",
        json!([]),
    );
    click_and_wait_for_decodes(&browser, "#apply-move", 1, 2);
    let after = browser.run(PART_MEAN, json!([part]));
    let dy = after[1].as_f64().unwrap() - before[1].as_f64().unwrap();
    assert!(
        (0.05..0.15).contains(&dy),
        "the part's surface moved {dy} in y: {before} -> {after}"
    );
    let edits = browser.text("#edit-list", SECONDS_30);
    assert!(edits.contains(&format!("move [{part}]")), "{edits}");
    save_screenshot(&browser, "07-editor-moved.png");

    // Undo brings the shape back; redo the move again.
    browser.click_on("#undo", SECONDS_30);
    browser.wait_until(
        "the undone move",
        "return document.querySelectorAll('#edit-list li[data-edit]').length === 0;",
        SECONDS_30,
    );
    click_and_wait_for_decodes(&browser, "#redo", 1, 1);

    // Drag the gizmo's y arrow up: a second move, decoded coarse while dragging.
    let ends = browser.run(
        "const c = document.getElementById('editor-canvas'); const v = c.viewer; \
         const r = c.getBoundingClientRect(); const g = v.gizmo; \
         const a = v.project(g), b = v.project([g[0], g[1] + v.gizmoLength(), g[2]]); \
         return [r.left + a[0] + 0.7 * (b[0] - a[0]), r.top + a[1] + 0.7 * (b[1] - a[1]), b[1] - a[1]];",
        json!([]),
    );
    let (x, y, up) = (
        ends[0].as_f64().unwrap(),
        ends[1].as_f64().unwrap(),
        ends[2].as_f64().unwrap(),
    );
    assert!(up < -10.0, "the y arrow points up on the screen: {ends}");
    browser.drag((x, y), (x, y - 40.0));
    browser.wait_until(
        "the dragged move in the edit list",
        "return document.querySelectorAll('#edit-list li[data-edit]').length === 2;",
        JOB_TIMEOUT,
    );
    let edits = browser.text("#edit-list", SECONDS_30);
    let second = edits.lines().nth(1).unwrap_or_default().to_string();
    assert!(
        second.starts_with(&format!("move [{part}] + twins by (0, 0.")),
        "{edits}"
    );

    // Swap the selection for a part of a donor picked on the donor's own view.
    browser.click_on("#choose-donor", SECONDS_30);
    browser.click_on(
        "#donor-picker figure[data-shape=\"training:5\"]",
        SECONDS_30,
    );
    browser.wait_until(
        "the donor drawn",
        "return Number(document.getElementById('donor-canvas').dataset.version) > 0;",
        JOB_TIMEOUT,
    );
    let donor_canvas = browser.wait("#donor-canvas", SECONDS_30);
    let donor_part = browser
        .run(
            "const c = document.getElementById('donor-canvas'); \
             return c.viewer.pick([c.clientWidth / 2, c.clientHeight / 2]);",
            json!([]),
        )
        .as_i64()
        .unwrap();
    assert!(donor_part >= 0, "no donor part at the centre of its view");
    browser.click_at(&donor_canvas, 0, 0);
    browser.wait_until(
        "the donor's part picked",
        &format!(
            "return document.getElementById('donor-canvas').dataset.selected === '{donor_part}';"
        ),
        SECONDS_30,
    );
    click_and_wait_for_decodes(&browser, "#swap", 3, 2);
    let edits = browser.text("#edit-list", SECONDS_30);
    assert!(
        edits.contains(&format!(
            "swap [{part}] for [{donor_part}] of training shape 5"
        )),
        "{edits}"
    );
    save_screenshot(&browser, "08-editor-swapped.png");

    // Keep: a job whose recipe is the edit list, with its lineage.
    browser.run(
        "document.getElementById('keep-name').value = 'moved-chair';",
        json!([]),
    );
    browser.click_on("#keep", SECONDS_30);
    let id: i64 = browser
        .text("#kept-job", JOB_TIMEOUT)
        .trim_start_matches("job #")
        .parse()
        .unwrap();
    let recipe = browser.text("#kept-recipe", SECONDS_30);
    assert!(
        recipe.contains(&format!(
            "shape = shape.translate([{part}], [0.0, 0.1, 0.0], #{{ mirror: true }});"
        )) && recipe.contains("save_shape(shape, \"moved-chair\");"),
        "{recipe}"
    );
    wait_succeeded(&daemon.addr, id);
    let (_, job) = http(&daemon.addr, "GET", &format!("/jobs/{id}"), &[], "");
    // An element's text as the driver reads it loses the final newline.
    assert_eq!(
        json_of(&job)["recipe_text"].as_str().unwrap().trim_end(),
        recipe
    );
    browser.click_on("#kept-job", SECONDS_30);
    browser.wait_until(
        "the kept job's lineage",
        "const l = document.getElementById('lineage'); return !!l && l.textContent.includes('edited.glb');",
        JOB_TIMEOUT,
    );
    save_screenshot(&browser, "09-kept-job.png");
    browser.goto(&format!("{base}/#/shapes"));
    browser.wait(
        "#saved-shapes [data-shape=\"saved:moved-chair\"]",
        SECONDS_30,
    );
}
