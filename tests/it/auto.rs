//! `"refraction": "auto"`: on every reference scene its choice stays within its budget
//! (the estimate it chose by is right) and its image within 1 dB of `ray-traced`'s; it
//! traces exactly the rays its chosen model cannot carry; and a scene that asks for
//! nothing expensive builds nothing expensive.

use lensfit::render::camera::Camera;
use lensfit::render::models::{BallLens, Domain, ExitStatus, FixedLens, exact};
use lensfit::render::raytrace::TraceScene;
use lensfit::render::scene::{Material, RefractionModel, RefuseFiles, Scene, SceneLimits, Shape};
use lensfit::render::score::{angular_error, psnr, unit_rgb8};
use lensfit::render::{Frame, Prepared, RenderOptions};

use crate::common;
use crate::real_glass;

const SCENES: [&str; 6] = [
    "sphere_ior1.50",
    "sphere_ior1.33",
    "lens_biconvex_R3_d0.6",
    "lens_planoconvex_R3_d0.4",
    "spot_glass",
    "vase_glass",
];

fn frame(scene: &Scene) -> (Frame, Prepared) {
    let options = RenderOptions {
        directions: true,
        ..RenderOptions::default()
    };
    let prepared = Prepared::new(scene, &options).unwrap();
    (prepared.render(&options).unwrap(), prepared)
}

fn directions(f: &Frame) -> Vec<[f64; 3]> {
    f.directions
        .as_ref()
        .unwrap()
        .iter()
        .map(|d| d.map(f64::from))
        .collect()
}

/// The bars, at the default budget (one pixel's angle), 4 spp, with Fresnel off and on:
/// the p95 exit-direction error on the pixels whose reference path crosses two surfaces
/// within the budget, or within 1.25× of `ray-traced`'s own p95 where that is larger;
/// the PSNR on the eroded mask (against `refract_only` without Fresnel, `full` with it)
/// within 1 dB of `ray-traced`'s. Prints each scene's estimate against the measurement
/// (the README's table).
#[test]
fn auto_meets_its_budget_on_every_reference() {
    for (name, fresnel) in SCENES.iter().flat_map(|n| [(*n, false), (*n, true)]) {
        let Some(r) = real_glass::load(name) else {
            return;
        };
        let scene = |model: &str| {
            let mut json = r.json.clone();
            json["refraction"] = model.into();
            json["fresnel"] = fresnel.into();
            json["spp"] = 4.into();
            Scene::from_json(
                json.to_string().as_bytes(),
                &SceneLimits::default(),
                &lensfit::render::scene::DirResolver::new(&r.dir),
            )
            .unwrap()
        };
        let (auto, prepared) = frame(&scene("auto"));
        let (traced, _) = frame(&scene("ray-traced"));
        let plan = prepared.auto_plan().unwrap();
        let region = r.region(2, 2);
        let got = angular_error(&directions(&auto), &r.dirs, &region).unwrap();
        let truth = angular_error(&directions(&traced), &r.dirs, &region).unwrap();
        let bar = plan.budget_deg.max(1.25 * truth.p95_deg);
        let mode = if fresnel { "full" } else { "refract_only" };
        let png = image::open(r.dir.join(format!("{name}_{mode}.png")))
            .unwrap()
            .to_rgb8();
        let reference = unit_rgb8(png.as_raw()).unwrap();
        let mask = if fresnel { &r.full_mask } else { &r.mask };
        let db = |f: &Frame| {
            psnr(&reference, &unit_rgb8(&f.srgb8()).unwrap(), mask)
                .unwrap()
                .db
        };
        let (auto_db, traced_db) = (db(&auto), db(&traced));
        for c in &plan.choices {
            let estimate = c
                .chosen()
                .map_or("–".to_string(), |e| format!("{:.1e}°", e.p95_deg));
            eprintln!(
                "{name} ({mode}): object {} domain {}: {} (estimated p95 {estimate}), \
                 measured p95 {:.4}° (ray-traced {:.4}°), budget {:.4}°, {:.1} dB \
                 (ray-traced {:.1} dB), {:.2}% of glass samples traced",
                c.object,
                c.domain,
                c.carrier.name(),
                got.p95_deg,
                truth.p95_deg,
                plan.budget_deg,
                auto_db,
                traced_db,
                100.0 * auto.samples.unwrap().traced_share(),
            );
        }
        assert!(
            got.p95_deg <= bar,
            "{name} ({mode}): p95 {}° over the bar {bar}°",
            got.p95_deg
        );
        assert!(
            auto_db >= traced_db - 1.0,
            "{name} ({mode}): {auto_db} dB against ray-traced's {traced_db} dB"
        );
    }
}

/// Two objects side by side: a thick biconvex lens of index 2.2 tilted 37° from the
/// view, whose exact trace through its caps leaves through the rim at some pixels (a
/// miss of the caps), and a ball of index 0.7 (a bubble's optics), whose exact trace
/// totally reflects at the front face outside 0.7 of its radius. `auto` chooses
/// `exact-lens` for both, and traces exactly the pixel-centre rays whose exact trace
/// through the lens reports TIR or a miss — and no others. The statuses are computed
/// here independently, from the analytic shapes. Pixels at the edge of a status region
/// (a neighbour with another status) may go either way: the frame's `f32` camera rays
/// and these `f64` ones differ in the last bits there; and the silhouettes' pixels (a
/// neighbour off the object) are left out, where the z-buffer's tessellated rim and the
/// analytic one differ.
#[test]
fn auto_traces_exactly_where_its_model_cannot_carry() {
    let json = br#"{ "camera": {"position": [0,0,8], "look_at": [0,0,0], "up": [0,1,0],
                     "fov_y_deg": 36, "width": 128, "height": 96},
      "environment": {"kind": "grid"},
      "objects": [
        {"shape": {"lens": {"rho1": 0.9, "rho2": -0.9, "thickness": 1.4,
                   "aperture": 1.0, "center": [-1.3,0,0], "axis": [0.6, 0, -0.8]}},
         "material": {"glass": {"ior": 2.2}}},
        {"shape": {"sphere": {"center": [1.3,0,0], "radius": 1}},
         "material": {"glass": {"ior": 0.7}}} ],
      "refraction": "auto", "fresnel": false }"#;
    let scene = Scene::from_json(json, &SceneLimits::default(), &RefuseFiles).unwrap();
    let (f, prepared) = frame(&scene);
    let plan = prepared.auto_plan().unwrap();
    assert_eq!(plan.choices.len(), 2);
    for c in &plan.choices {
        assert_eq!(c.carrier.name(), "exact-lens", "{c:?}");
    }
    let traced = f.traced.as_ref().unwrap();
    let domains: Vec<Domain> = scene
        .objects()
        .iter()
        .map(|o| match (&o.shape, &o.material) {
            (Shape::Lens(l), Material::Glass(g)) => Domain::Fixed(FixedLens::from_shape(l, g.ior)),
            (Shape::Sphere(s), Material::Glass(g)) => Domain::Ball(BallLens::new(s, g.ior)),
            _ => unreachable!(),
        })
        .collect();
    let camera = Camera::new(scene.camera());
    let truth = TraceScene::from_scene(&scene).unwrap();
    let (w, h) = (camera.width as usize, camera.height as usize);
    let depth = scene.settings().max_depth;
    // Per pixel centre: `None` off the glass, else the object and its exact status.
    let status: Vec<Option<(usize, ExitStatus)>> = (0..w * h)
        .map(|i| {
            let d = camera.pixel_direction((i % w) as f64 + 0.5, (i / w) as f64 + 0.5);
            let hit = truth.intersect(&camera.origin, &d)?;
            let domain = domains.get(hit.object)?;
            Some((hit.object, exact(domain, &camera.origin, &d, depth).1))
        })
        .collect();
    let mut seen = [[0usize; 3]; 2];
    for y in 1..h - 1 {
        for x in 1..w - 1 {
            let i = y * w + x;
            let Some((object, s)) = status[i] else {
                continue;
            };
            let around = [i - 1, i + 1, i - w, i + w].map(|j| status[j]);
            if around.iter().any(|n| *n != Some((object, s))) {
                continue;
            }
            let kind = match s {
                ExitStatus::Ok => 0,
                ExitStatus::Tir => 1,
                ExitStatus::Miss => 2,
            };
            seen[object][kind] += 1;
            assert_eq!(
                traced[i],
                s != ExitStatus::Ok,
                "pixel ({x}, {y}) on object {object}: status {s:?}, traced {}",
                traced[i]
            );
        }
    }
    // The scene does what it was built for: the lens's rim misses, the bubble's TIR,
    // and both carried elsewhere, in numbers.
    let [lens, ball] = seen;
    assert!(lens[0] >= 300 && lens[2] >= 10, "lens ok/tir/miss {lens:?}");
    assert!(
        ball[0] >= 300 && ball[1] >= 300,
        "ball ok/tir/miss {ball:?}"
    );
    let counts = f.samples.unwrap();
    assert!(counts.traced > 0 && counts.traced < counts.glass);
}

/// Counters of what a preparation built: a scene asking for nothing expensive builds
/// nothing expensive.
#[test]
fn nothing_expensive_is_built_for_a_scene_that_asks_for_none() {
    let lens_obj = std::fs::read_to_string(common::fixture("biconvex.obj")).unwrap();
    let mesh_scene = |model: &str, prefilter: bool| {
        let json = serde_json::json!({
            "camera": {"position": [0, 0, 40], "look_at": [0, 0, 0], "up": [0, 1, 0],
                       "fov_y_deg": 30, "width": 64, "height": 64},
            "environment": {"kind": "grid"},
            "objects": [{"shape": {"mesh": {"obj": lens_obj}},
                         "material": {"glass": {"ior": 1.5}}}],
            "refraction": model, "fresnel": false, "prefilter": prefilter,
        });
        Scene::from_json(
            json.to_string().as_bytes(),
            &SceneLimits::default(),
            &RefuseFiles,
        )
        .unwrap()
    };
    let built = |scene: &Scene| {
        let options = RenderOptions::default();
        let p = Prepared::new(scene, &options).unwrap();
        p.render(&options).unwrap();
        (p.built(), p)
    };
    // `none`, unfiltered: no lens, no BVH, no mip level; the faces the view reaches.
    let (b, _) = built(&mesh_scene("none", false));
    assert_eq!((b.lens_domains, b.bvh_nodes), (0, 0), "{b:?}");
    assert_eq!(b.environment.mip_levels, 0, "{b:?}");
    assert!(b.environment.faces >= 1 && b.environment.faces < 6, "{b:?}");
    // `paraxial-lens`: one fitted lens, still no BVH.
    let (b, _) = built(&mesh_scene("paraxial-lens", true));
    assert_eq!((b.lens_domains, b.bvh_nodes), (1, 0), "{b:?}");
    // `ray-traced`: a BVH and no z-buffer, no lens.
    let (b, _) = built(&mesh_scene("ray-traced", true));
    assert!(b.bvh_nodes > 0 && b.z_buffer_triangles == 0 && b.lens_domains == 0);
    // `auto` of a mesh: the BVH its probes and fallbacks trace, and its one fitted lens
    // or, where that is off by more than the budget, the cap sheets (one a side) it
    // chose instead.
    let (b, p) = built(&mesh_scene("auto", true));
    assert!(b.bvh_nodes > 0 && b.z_buffer_triangles > 0);
    let plan = p.auto_plan().unwrap();
    assert_eq!(plan.choices.len(), 1);
    let sheets = plan.choices[0].chosen().is_some_and(|e| e.sheets);
    assert_eq!(b.lens_domains, if sheets { 2 } else { 1 }, "{b:?} {plan:?}");
    // Under a budget the fitted lens meets, no sheets are built.
    let loose = {
        let mut json = serde_json::to_value(&lens_obj).unwrap();
        json = serde_json::json!({
            "camera": {"position": [0, 0, 40], "look_at": [0, 0, 0], "up": [0, 1, 0],
                       "fov_y_deg": 30, "width": 64, "height": 64},
            "environment": {"kind": "grid"},
            "objects": [{"shape": {"mesh": {"obj": json}},
                         "material": {"glass": {"ior": 1.5}}}],
            "refraction": "auto", "fresnel": false, "max_error_deg": 20,
        });
        Scene::from_json(
            json.to_string().as_bytes(),
            &SceneLimits::default(),
            &RefuseFiles,
        )
        .unwrap()
    };
    let (b, p) = built(&loose);
    let plan = p.auto_plan().unwrap();
    assert!(
        plan.choices[0].chosen().is_some_and(|e| !e.sheets),
        "{plan:?}"
    );
    assert_eq!(b.lens_domains, 1, "{b:?}");
    // `auto` of a small, distant analytic ball: one ball lens, no BVH (the tracer's
    // sphere is analytic), and it is carried by a lens model, none of it traced.
    let json = br#"{ "camera": {"position": [0,0,200], "look_at": [0,0,0], "up": [0,1,0],
                     "fov_y_deg": 30, "width": 64, "height": 64},
      "objects": [ {"shape": {"sphere": {"center": [0,0,0], "radius": 1}},
                    "material": {"glass": {"ior": 1.5}}} ],
      "refraction": "auto" }"#;
    let scene = Scene::from_json(json, &SceneLimits::default(), &RefuseFiles).unwrap();
    let (b, p) = built(&scene);
    assert_eq!((b.lens_domains, b.bvh_nodes), (1, 0), "{b:?}");
    let plan = p.auto_plan().unwrap();
    assert!(plan.choices[0].probes > 0, "{plan:?}");
    assert_ne!(plan.choices[0].carrier.name(), "ray-traced", "{plan:?}");
    // The demo's `scene` environment: a map per glass object under a lens model and
    // none under `ray-traced`; under `auto`, a map for each object a model carries and
    // none for one it traces throughout. Without Fresnel both are carried at one
    // pixel's angle (the lens mesh through its cap sheets); under a budget no model
    // meets, or with Fresnel (the glass reflects 4% inside at each exit, which only a
    // trace follows), neither is.
    let limits = SceneLimits::default();
    let demo = lensfit::render::demo::scene(96, 60, &limits).unwrap();
    let (b, _) = built(&demo);
    assert_eq!(b.object_maps, 2, "{b:?}");
    for (fresnel, budget, carried) in [(false, None, 2), (false, Some(1e-9), 0), (true, None, 0)] {
        let scene = demo
            .clone()
            .with_refraction(RefractionModel::Auto)
            .with_fresnel(fresnel)
            .with_max_error_deg(budget, &limits)
            .unwrap();
        let (b, p) = built(&scene);
        let plan = p.auto_plan().unwrap();
        let models = (0..demo.objects().len())
            .filter(|&i| plan.models_any(i))
            .count();
        assert_eq!(
            (b.object_maps, models),
            (carried, carried),
            "{b:?} {plan:?}"
        );
        if fresnel {
            // Both objects are glass of index 1.45–1.5: traced whatever the probes
            // said, so none is probed and the frame is `ray-traced`'s, built as it is.
            assert_eq!(plan.probes, 0, "{plan:?}");
            assert_eq!((b.z_buffer_triangles, b.lens_domains), (0, 0), "{b:?}");
        }
    }
    let (b, _) = built(&demo.with_refraction(RefractionModel::RayTraced));
    assert_eq!(b.object_maps, 0, "{b:?}");
}

/// A budget set in the scene is the one used; absent, the default is one pixel's angle;
/// a looser budget never picks a dearer model.
#[test]
fn the_budget_is_the_scene_s_or_one_pixel() {
    let scene = |budget: Option<f64>| {
        let extra = budget.map_or(String::new(), |b| format!(", \"max_error_deg\": {b}"));
        let json = format!(
            r#"{{ "camera": {{"position": [0,0,5], "look_at": [0,0,0], "up": [0,1,0],
                 "fov_y_deg": 30, "width": 48, "height": 48}},
              "objects": [ {{"shape": {{"sphere": {{"center": [0,0,0], "radius": 1}}}},
                            "material": {{"glass": {{"ior": 1.5}}}}}} ],
              "refraction": "auto"{extra} }}"#
        );
        Scene::from_json(json.as_bytes(), &SceneLimits::default(), &RefuseFiles).unwrap()
    };
    let plan = |budget| {
        let s = scene(budget);
        let p = Prepared::new(&s, &RenderOptions::default()).unwrap();
        p.auto_plan().unwrap().clone()
    };
    let default = plan(None);
    assert!(default.default_budget);
    let pixel = 2.0 * (15f64.to_radians().tan() / 48.0).atan();
    assert!((default.budget_deg - pixel.to_degrees()).abs() < 1e-12);
    let rank = |p: &lensfit::render::auto::Plan| {
        let name = p.choices[0].carrier.name();
        [
            "none",
            "single-interface",
            "paraxial-lens",
            "exact-lens",
            "ray-traced",
        ]
        .iter()
        .position(|m| *m == name)
        .unwrap()
    };
    let mut last = usize::MAX;
    for b in [0.01, 1.0, 40.0, 100.0, 180.0] {
        let p = plan(Some(b));
        assert!(!p.default_budget && p.budget_deg == b);
        assert!(rank(&p) <= last, "budget {b}: {:?}", p.choices[0]);
        last = rank(&p);
    }
    // The loosest budget lets the ball go unrefracted.
    assert_eq!(last, 0);
}

/// `lensfit render --json` under `auto`: the choice per domain and the frame's share of
/// traced samples on stdout, one line per domain on stderr.
#[test]
fn the_cli_reports_what_auto_chose() {
    let dir = tempfile_dir();
    let scene = dir.join("ball.json");
    std::fs::write(
        &scene,
        br#"{ "camera": {"position": [0,0,5], "look_at": [0,0,0], "up": [0,1,0],
              "fov_y_deg": 30, "width": 32, "height": 32},
      "objects": [ {"shape": {"sphere": {"center": [0,0,0], "radius": 1}},
                    "material": {"glass": {"ior": 1.5}}} ],
      "refraction": "auto", "max_error_deg": 0.5 }"#,
    )
    .unwrap();
    let out = std::process::Command::new(common::lensfit_bin())
        .arg("render")
        .arg(&scene)
        .arg("-o")
        .arg(dir.join("ball.png"))
        .arg("--json")
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let report: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let auto: lensfit::api::auto::AutoReport =
        serde_json::from_value(report["auto"].clone()).unwrap();
    assert_eq!(auto.budget_deg, 0.5);
    assert!(!auto.default_budget);
    assert_eq!(auto.domains.len(), 1);
    assert_eq!(auto.domains[0].candidates.len(), 4);
    assert!(auto.traced_share.is_some() && auto.glass_samples.unwrap() > 0);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("auto: budget p95 ≤ 0.5000°"), "{stderr}");
    assert!(stderr.contains("object 0 domain 0: "), "{stderr}");
    std::fs::remove_dir_all(&dir).ok();
}

fn tempfile_dir() -> std::path::PathBuf {
    let dir = std::env::temp_dir().join(format!(
        "lensfit-auto-{}-{}",
        std::process::id(),
        std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_nanos())
    ));
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// A tessellated lens squashed 15% across (the demo's): no spherical lens carries it
/// within one pixel's angle, so `auto` builds its cap sheets and refracts through them;
/// against `ray-traced`'s own directions its p95 on the lens's pixels stays within the
/// budget, and it traces exactly only the few rays the sheets cannot carry.
#[test]
fn a_squashed_lens_goes_through_its_cap_sheets() {
    let limits = SceneLimits::default();
    let demo = lensfit::render::demo::scene(160, 100, &limits).unwrap();
    let scene = |model| demo.clone().with_refraction(model).with_fresnel(false);
    let (auto, prepared) = frame(&scene(RefractionModel::Auto));
    let (traced, _) = frame(&scene(RefractionModel::RayTraced));
    let plan = prepared.auto_plan().unwrap();
    let lens = plan
        .choices
        .iter()
        .find(|c| c.object == 0)
        .expect("the lens mesh's choice");
    let chosen = lens.chosen().expect("a model carries the lens");
    assert!(
        chosen.sheets && chosen.model == RefractionModel::ExactLens,
        "{lens:?}"
    );
    // The fitted lens is far off: that is why the sheets were built.
    assert!(
        lens.estimates.iter().all(|e| e.sheets || e.p95_deg > 10.0),
        "{lens:?}"
    );
    // The lens's pixels: where the exact path is bent and the lens is the object seen.
    let camera = Camera::new(demo.camera());
    let (w, h) = (camera.width as usize, camera.height as usize);
    let truth = directions(&traced);
    let on_lens: Vec<bool> = (0..w * h)
        .map(|i| {
            let d = camera.pixel_direction((i % w) as f64 + 0.5, (i / w) as f64 + 0.5);
            let d = d / d.norm();
            let bent = 1.0 - d.dot(&nalgebra::Vector3::from(truth[i])) > 1e-9;
            bent && (i % w) < w / 2
        })
        .collect();
    let region = lensfit::render::score::Mask::new(w, h, on_lens).unwrap();
    assert!(region.count() > 500, "{} lens pixels", region.count());
    let got = angular_error(&directions(&auto), &truth, &region).unwrap();
    assert!(
        got.p95_deg <= plan.budget_deg,
        "p95 {}° over the budget {}°",
        got.p95_deg,
        plan.budget_deg
    );
    let counts = auto.samples.unwrap();
    assert!(counts.traced_share() < 0.05, "{counts:?}");
}

/// With Fresnel, the light a glass reflects back inside after its entry is in the
/// image, and only a trace follows it: a ball of index 1.5 (4% at the exit alone) is
/// traced throughout; one of index 1.005 (6e-6 a face, more only near its rim) is
/// still carried by a lens model. (At 1.02, 12% of the probes, along the rim, reflect
/// more than 1/255 inside: traced too.)
#[test]
fn with_fresnel_a_lens_stands_only_where_little_reflects_inside() {
    let plan = |ior: f64| {
        let json = format!(
            r#"{{ "camera": {{"position": [0,0,5], "look_at": [0,0,0], "up": [0,1,0],
                 "fov_y_deg": 30, "width": 64, "height": 64}},
              "objects": [ {{"shape": {{"sphere": {{"center": [0,0,0], "radius": 1}}}},
                            "material": {{"glass": {{"ior": {ior}}}}}}} ],
              "refraction": "auto", "fresnel": true, "max_error_deg": 5 }}"#
        );
        let s = Scene::from_json(json.as_bytes(), &SceneLimits::default(), &RefuseFiles).unwrap();
        let p = Prepared::new(&s, &RenderOptions::default()).unwrap();
        p.auto_plan().unwrap().choices[0].clone()
    };
    let dense = plan(1.5);
    assert_eq!(dense.carrier.name(), "ray-traced", "{dense:?}");
    assert!(dense.reflected_share > 0.99, "{dense:?}");
    let thin = plan(1.005);
    assert_ne!(thin.carrier.name(), "ray-traced", "{thin:?}");
    assert!(thin.reflected_share < 0.05, "{thin:?}");
}

/// Many glass objects share the probes: 144 small balls at 96² are probed at most a
/// quarter of the pixels or 4 × TARGET over them all, beside the coarse grid (every
/// pixel here), and each still gets a choice made on its own probes.
#[test]
fn many_objects_share_the_probes() {
    let mut objects = Vec::new();
    for i in 0..12 {
        for j in 0..12 {
            objects.push(serde_json::json!({
                "shape": {"sphere": {"center": [i as f64 - 5.5, j as f64 - 5.5, 0], "radius": 0.3}},
                "material": {"glass": {"ior": 1.5}}}));
        }
    }
    let json = serde_json::json!({
        "camera": {"position": [0, 0, 30], "look_at": [0, 0, 0], "up": [0, 1, 0],
                   "fov_y_deg": 30, "width": 96, "height": 96},
        "objects": objects, "refraction": "auto", "fresnel": false,
    });
    let scene = Scene::from_json(
        json.to_string().as_bytes(),
        &SceneLimits::default(),
        &RefuseFiles,
    )
    .unwrap();
    let (_, p) = frame(&scene);
    let plan = p.auto_plan().unwrap();
    assert_eq!(plan.choices.len(), 144);
    let refined_cap = (96 * 96 / 4).max(4 * lensfit::render::auto::TARGET);
    assert!(
        plan.probes <= 96 * 96 + refined_cap,
        "{} probes",
        plan.probes
    );
    assert!(plan.choices.iter().all(|c| c.probes > 0), "{plan:?}");
}
