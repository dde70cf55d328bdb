//! The scene JSON's parsing, lifting and checks, field by field.

use base64::Engine as _;
use base64::engine::general_purpose::STANDARD;

use super::*;
use crate::error::{Error, Result};
use crate::math::Vec3;
use crate::mesh::NormalMode;

const BASE: &str = r#"{ "camera": {"position": [0,0,5], "look_at": [0,0,0], "up": [0,1,0],
    "fov_y_deg": 30, "width": 32, "height": 16},
    "environment": {"kind": "grid"},
    "objects": [ {"shape": {"sphere": {"center": [0,0,0], "radius": 1}},
                  "material": {"glass": {"ior": 1.5}}} ],
    "refraction": "paraxial-lens", "fresnel": false }"#;

fn parse(s: &str) -> Result<Scene> {
    Scene::from_json(s.as_bytes(), &SceneLimits::default(), &RefuseFiles)
}

/// Replaces the first occurrence of `from` in the base scene and expects a scene error
/// naming `field`.
fn check_field_error(from: &str, to: &str, field: &str) {
    let s = BASE.replacen(from, to, 1);
    assert_ne!(s, BASE, "pattern {from:?} not found");
    match parse(&s) {
        Err(Error::Scene { field: f, .. }) => assert_eq!(f, field, "for {to}"),
        other => panic!("expected a scene error on {field}, got {other:?}"),
    }
}

#[test]
fn design_example_parses_with_defaults() {
    let s = parse(BASE).unwrap();
    assert_eq!(s.camera().width, 32);
    assert_eq!(s.camera().height, 16);
    assert_eq!(s.settings().spp, 1);
    assert_eq!(s.settings().max_depth, 16);
    assert_eq!(s.settings().lights.len(), 1);
    assert!(!s.settings().fresnel);
    let Material::Glass(g) = s.objects()[0].material else {
        panic!("glass expected")
    };
    assert_eq!(g.ior, 1.5);
    assert_eq!(g.diffuse, 0.0);
    assert_eq!(g.specular, 0.0);
}

#[test]
fn every_bad_field_is_named() {
    check_field_error(
        "\"fov_y_deg\": 30",
        "\"fov_y_deg\": 180",
        "camera.fov_y_deg",
    );
    check_field_error("\"fov_y_deg\": 30", "\"fov_y_deg\": 0", "camera.fov_y_deg");
    check_field_error("\"width\": 32", "\"width\": 0", "camera.width");
    check_field_error("\"height\": 16", "\"height\": -3", "camera.height");
    check_field_error("\"up\": [0,1,0]", "\"up\": [0,0,0]", "camera.up");
    check_field_error("\"up\": [0,1,0]", "\"up\": [0,0,2]", "camera.up");
    check_field_error(
        "\"look_at\": [0,0,0]",
        "\"look_at\": [0,0,5]",
        "camera.look_at",
    );
    check_field_error(
        "\"radius\": 1",
        "\"radius\": -1",
        "objects[0].shape.sphere.radius",
    );
    check_field_error(
        "\"ior\": 1.5",
        "\"ior\": 0",
        "objects[0].material.glass.ior",
    );
    check_field_error("\"paraxial-lens\"", "\"fast\"", "refraction");
    check_field_error(
        "\"fresnel\": false",
        "\"fresnel\": false, \"max_error_deg\": 0",
        "max_error_deg",
    );
    check_field_error(
        "\"fresnel\": false",
        "\"fresnel\": false, \"max_error_deg\": 181",
        "max_error_deg",
    );
    check_field_error("\"fresnel\": false", "\"spp\": 0", "spp");
    check_field_error(
        "\"ior\": 1.5",
        "\"ior\": 1.5, \"tint\": [2, 0, 0]",
        "objects[0].material.glass.tint",
    );
    check_field_error(
        "{\"kind\": \"grid\"}",
        "{\"kind\": \"grid\", \"resolution\": 0}",
        "environment.resolution",
    );
    check_field_error(
        "{\"kind\": \"grid\"}",
        "{\"kind\": \"scene\", \"background\": {\"kind\": \"scene\"}}",
        "environment.background.kind",
    );
}

#[test]
fn lens_shapes_are_checked() {
    let lens = |rho1: f64, rho2: f64, t: f64, a: f64, axis: &str| {
        BASE.replacen(
            "{\"sphere\": {\"center\": [0,0,0], \"radius\": 1}}",
            &format!(
                "{{\"lens\": {{\"rho1\": {rho1}, \"rho2\": {rho2}, \"thickness\": {t}, \
                 \"aperture\": {a}, \"center\": [0,0,0], \"axis\": {axis}}}}}"
            ),
            1,
        )
    };
    let ok = parse(&lens(1.0 / 3.0, -1.0 / 3.0, 0.6, 1.0, "[0,0,-2]")).unwrap();
    let Shape::Lens(l) = &ok.objects()[0].shape else {
        panic!("lens expected")
    };
    assert_eq!(l.axis, Vec3::new(0.0, 0.0, -1.0));
    assert!((l.vertex1() - Vec3::new(0.0, 0.0, 0.3)).norm() < 1e-15);
    // Ball lens as a lens: knife edge, allowed.
    assert!(parse(&lens(1.0, -1.0, 2.0, 1.0, "[0,0,1]")).is_ok());
    let field = |s: &str| match parse(s) {
        Err(Error::Scene { field, .. }) => field,
        other => panic!("expected a scene error, got {other:?}"),
    };
    assert_eq!(
        field(&lens(1.0, -1.0, 0.5, 1.0, "[0,0,1]")),
        "objects[0].shape.lens.thickness"
    );
    assert_eq!(
        field(&lens(2.0, -1.0, 3.0, 1.0, "[0,0,1]")),
        "objects[0].shape.lens.rho1"
    );
    assert_eq!(
        field(&lens(0.1, -0.1, 0.0, 1.0, "[0,0,1]")),
        "objects[0].shape.lens.thickness"
    );
    assert_eq!(
        field(&lens(0.1, -0.1, 0.2, 1.0, "[0,0,0]")),
        "objects[0].shape.lens.axis"
    );
    assert_eq!(
        field(&lens(0.1, -0.1, 0.2, -1.0, "[0,0,1]")),
        "objects[0].shape.lens.aperture"
    );
}

#[test]
fn malformed_json_and_unknown_fields_are_parse_errors() {
    for s in [
        "",
        "{",
        "[]",
        &BASE.replacen("\"fov_y_deg\"", "\"fov\"", 1),
        &BASE.replacen("[0,0,5]", "[0,5]", 1),
        &BASE.replacen("{\"kind\": \"grid\"}", "{\"kind\": \"sky\"}", 1),
        &BASE.replacen("\"fresnel\": false", "\"fresnel\": false, \"colour\": 1", 1),
        &BASE.replacen("\"width\": 32", "\"width\": 1e999", 1),
        // `null` is not a value of an optional field (absent means the default).
        &BASE.replacen("\"fresnel\": false", "\"fresnel\": null", 1),
        &BASE.replacen("\"up\": [0,1,0]", "\"up\": null", 1),
        &BASE.replacen("{\"ior\": 1.5}", "{\"ior\": null}", 1),
        &BASE.replacen(
            "{\"kind\": \"grid\"}",
            "{\"kind\": \"grid\", \"resolution\": null}",
            1,
        ),
        &BASE.replacen(
            "\"fresnel\": false",
            "\"fresnel\": false, \"max_depth\": null",
            1,
        ),
    ] {
        assert!(
            matches!(parse(s), Err(Error::Parse { .. })),
            "{s:?} gave {:?}",
            parse(s)
        );
    }
}

#[test]
fn limits_are_enforced() {
    let tight = SceneLimits {
        max_pixels: 100,
        ..SceneLimits::default()
    };
    let r = Scene::from_json(BASE.as_bytes(), &tight, &RefuseFiles);
    assert!(
        matches!(r, Err(Error::TooLarge { what: "pixels", .. })),
        "{r:?}"
    );
    let tight = SceneLimits {
        max_spp: 4,
        ..SceneLimits::default()
    };
    let s = BASE.replacen("\"fresnel\": false", "\"spp\": 5", 1);
    assert!(matches!(
        Scene::from_json(s.as_bytes(), &tight, &RefuseFiles),
        Err(Error::Scene { field, .. }) if field == "spp"
    ));
    let tight = SceneLimits {
        max_samples: 32 * 16 * 3,
        ..SceneLimits::default()
    };
    let s = BASE.replacen("\"fresnel\": false", "\"spp\": 4", 1);
    assert!(matches!(
        Scene::from_json(s.as_bytes(), &tight, &RefuseFiles),
        Err(Error::TooLarge { .. })
    ));
    let tight = SceneLimits {
        max_triangles: 1,
        ..SceneLimits::default()
    };
    let s = BASE.replacen(
        "{\"sphere\": {\"center\": [0,0,0], \"radius\": 1}}",
        r#"{"mesh": {"obj": "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nf 1 2 3\nf 1 2 4\n"}}"#,
        1,
    );
    assert!(matches!(
        Scene::from_json(s.as_bytes(), &tight, &RefuseFiles),
        Err(Error::SceneResource { ref source, .. })
            if matches!(**source, Error::TooLarge { what: "triangles", .. })
    ));
}

#[test]
fn file_references_go_through_the_resolver() {
    let s = BASE.replacen(
        "{\"kind\": \"grid\"}",
        r#"{"kind": "cube", "faces": {"px": "a.png", "nx": "b.png", "py": "c.png",
            "ny": "d.png", "pz": "e.png", "nz": "f.png"}}"#,
        1,
    );
    match parse(&s) {
        Err(Error::SceneResource { field, source }) => {
            assert_eq!(field, "environment.faces.px");
            assert!(matches!(*source, Error::FileRefused { ref path } if path == "a.png"));
        }
        other => panic!("expected a refused file, got {other:?}"),
    }
    let seen = std::cell::RefCell::new(Vec::new());
    let resolver = |p: &str| -> Result<Vec<u8>> {
        seen.borrow_mut().push(p.to_owned());
        Ok(p.as_bytes().to_vec())
    };
    let scene = Scene::from_json(s.as_bytes(), &SceneLimits::default(), &resolver).unwrap();
    assert_eq!(
        *seen.borrow(),
        ["a.png", "b.png", "c.png", "d.png", "e.png", "f.png"]
    );
    let EnvironmentSpec::Cube { faces } = scene.environment() else {
        panic!("cube expected")
    };
    assert_eq!(faces[5], b"f.png");

    let mesh = BASE.replacen(
        "{\"sphere\": {\"center\": [0,0,0], \"radius\": 1}}",
        r#"{"mesh": {"path": "/etc/hostname"}}"#,
        1,
    );
    assert!(matches!(
        parse(&mesh),
        Err(Error::SceneResource { ref field, .. }) if field == "objects[0].shape.mesh.path"
    ));
}

#[test]
fn embedded_images_need_no_resolver() {
    let png = b"\x89PNG\r\n\x1a\n0123456789abcdef".to_vec();
    let b64 = STANDARD.encode(&png);
    let uri = format!("data:image/png;base64,{b64}");
    // Bare base64 of an OpenEXR file, known by its magic number.
    let exr = b"\x76\x2F\x31\x01\x02\0\0\0channels\0chlist\0".to_vec();
    let exr64 = STANDARD.encode(&exr);
    let faces = format!(
        r#"{{"kind": "cube", "faces": {{"px": "{b64}", "nx": "{uri}", "py": "{exr64}",
            "ny": "{b64}", "pz": "{b64}", "nz": "{b64}"}}}}"#
    );
    let s = BASE.replacen("{\"kind\": \"grid\"}", &faces, 1);
    let scene = parse(&s).unwrap();
    let EnvironmentSpec::Cube { faces } = scene.environment() else {
        panic!("cube expected")
    };
    assert_eq!(faces[2], exr);
    assert!(faces.iter().enumerate().all(|(i, f)| i == 2 || *f == png));
    let bad = BASE.replacen(
        "{\"kind\": \"grid\"}",
        r#"{"kind": "equirect", "image": "data:image/png;base64,@@@@"}"#,
        1,
    );
    assert!(
        matches!(parse(&bad), Err(Error::Scene { ref field, .. }) if field == "environment.image")
    );
    // Padding may be left off.
    let odd = b"\x89PNG\r\n\x1a\nab".to_vec();
    let unpadded = STANDARD.encode(&odd);
    let unpadded = unpadded.trim_end_matches('=');
    assert_ne!(unpadded.len() % 4, 0);
    let equirect =
        format!(r#"{{"kind": "equirect", "image": "data:image/png;base64,{unpadded}"}}"#);
    let scene = parse(&BASE.replacen("{\"kind\": \"grid\"}", &equirect, 1)).unwrap();
    let EnvironmentSpec::Equirect { image } = scene.environment() else {
        panic!("equirect expected")
    };
    assert_eq!(**image, odd);
}

#[test]
fn obj_meshes_are_placed_and_checked() {
    let s = BASE.replacen(
        "{\"sphere\": {\"center\": [0,0,0], \"radius\": 1}}",
        r#"{"mesh": {"obj": "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n", "scale": 2, "translate": [1, 0, 0]}}"#,
        1,
    );
    let scene = parse(&s).unwrap();
    let Shape::Mesh(m) = &scene.objects()[0].shape else {
        panic!("mesh expected")
    };
    assert_eq!(m.mesh.positions()[1], Vec3::new(3.0, 0.0, 0.0));
    assert_eq!(m.normals, NormalMode::Auto);
    let bad = s.replacen("\"scale\": 2", "\"scale\": 0", 1);
    assert!(
        matches!(parse(&bad), Err(Error::Scene { ref field, .. }) if field == "objects[0].shape.mesh.scale")
    );
    let bad = s.replacen("v 0 1 0", "v 0 1 nan", 1);
    assert!(
        matches!(parse(&bad), Err(Error::SceneResource { ref field, .. }) if field == "objects[0].shape.mesh.obj")
    );
    let two = s.replacen("\"scale\": 2", "\"path\": \"x.obj\"", 1);
    assert!(
        matches!(parse(&two), Err(Error::Scene { ref field, .. }) if field == "objects[0].shape.mesh")
    );
}

#[test]
fn kay_greenberg_defaults_follow_fresnel() {
    let k = KayGreenberg::for_ior(1.0);
    assert_eq!((k.kmin, k.kmax), (1.0, 1.0));
    let k = KayGreenberg::for_ior(1.5);
    // (1 − 0.04)² at normal incidence.
    assert!((k.kmax - 0.9216).abs() < 1e-12, "{}", k.kmax);
    assert!(k.kmin > 0.3 && k.kmin < 0.45, "{}", k.kmin);
}

#[test]
fn model_names_round_trip() {
    for m in RefractionModel::ALL {
        assert_eq!(RefractionModel::from_name(m.name()).unwrap(), m);
        assert_eq!(m.to_string().parse::<RefractionModel>().unwrap(), m);
    }
}

#[test]
fn sag_is_stable_and_signed() {
    assert_eq!(sag(0.0, 5.0), Some(0.0));
    let s = sag(1e-9, 1.0).unwrap();
    assert!((s - 0.5e-9).abs() < 1e-24);
    assert_eq!(sag(-1.0, 1.0), Some(-1.0));
    assert_eq!(sag(2.0, 1.0), None);
}
