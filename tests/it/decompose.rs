//! Lens domains: analytic lenses alone, fused and side by side, the budget's
//! monotonicity and limits, the shared meshes, and the multi-lens refraction.

use lensfit::decompose::{Budget, Decomposition, DomainKind, decompose};
use lensfit::math::{Mat3, Vec3};
use lensfit::mesh::r#gen::{self, LensSpec};
use lensfit::mesh::{Mesh, adjacency, triangle_normals};

/// A generated lens moved so that its centre sits at `at`.
fn lens_at(spec: &LensSpec, at: Vec3, rings: u32, segments: u32) -> Mesh {
    r#gen::lens(spec, rings, segments)
        .unwrap()
        .transformed(&Mat3::identity(), &at, 1.0)
        .unwrap()
}

/// The two rim triangles of `mesh` (faces `range`) forming the quad whose outward
/// normal points most along `dir`.
fn rim_quad(mesh: &Mesh, range: std::ops::Range<usize>, dir: &Vec3) -> [usize; 2] {
    let normals = triangle_normals(mesh);
    let adj = adjacency(mesh);
    let rim = |t: usize| normals[t].z.abs() < 1e-9;
    let best = range
        .clone()
        .filter(|&t| rim(t))
        // Of the two columns facing `dir` equally, the one on the +y side.
        .max_by(|&a, &b| {
            let key = |t: usize| normals[t].dot(dir) + 1e-6 * normals[t].y;
            key(a).total_cmp(&key(b)).then(b.cmp(&a))
        })
        .unwrap();
    // Its partner across the quad's diagonal: the rim neighbour facing the same way.
    let partner = adj
        .neighbors(best)
        .iter()
        .map(|&t| t as usize)
        .filter(|&t| rim(t) && (normals[t] - normals[best]).norm() < 1e-12)
        .min()
        .unwrap();
    [best, partner]
}

/// The boundary loop (directed as in the removed triangles) of two triangles forming a quad.
fn quad_edges(tris: &[[u32; 3]; 2]) -> Vec<(u32, u32)> {
    let mut edges = Vec::new();
    for t in tris {
        for k in 0..3 {
            edges.push((t[k], t[(k + 1) % 3]));
        }
    }
    let shared: Vec<(u32, u32)> = edges
        .iter()
        .copied()
        .filter(|&(a, b)| edges.contains(&(b, a)))
        .collect();
    edges.retain(|e| !shared.contains(e));
    edges
}

/// Two lenses side by side along `x`, `gap` apart at their rims, fused by a short
/// square tube of glass joining one rim quad of each: one closed, consistently wound
/// surface.
fn fused_pair(a: &LensSpec, b: &LensSpec, gap: f64) -> Mesh {
    let la = lens_at(a, Vec3::new(-(a.aperture + 0.5 * gap), 0.0, 0.0), 24, 64);
    let lb = lens_at(b, Vec3::new(b.aperture + 0.5 * gap, 0.0, 0.0), 24, 64);
    let na = la.triangles().len();
    let both = Mesh::merge(&[la, lb]).unwrap();
    let qa = rim_quad(&both, 0..na, &Vec3::x());
    let qb = rim_quad(&both, na..both.triangles().len(), &-Vec3::x());
    let tris = both.triangles();
    let ea = quad_edges(&[tris[qa[0]], tris[qa[1]]]);
    let eb = quad_edges(&[tris[qb[0]], tris[qb[1]]]);
    let p = both.positions();
    // Each corner of A's hole joins the corner of B's hole on the same (low/high y,
    // low/high z) side.
    let corner = |edges: &[(u32, u32)], v: u32| -> (bool, bool) {
        let n = edges.len() as f64;
        let (my, mz) = edges.iter().fold((0.0, 0.0), |(y, z), e| {
            (y + p[e.0 as usize].y / n, z + p[e.0 as usize].z / n)
        });
        (p[v as usize].y < my, p[v as usize].z < mz)
    };
    let partner = |v: u32| -> u32 {
        let side = corner(&ea, v);
        eb.iter()
            .map(|e| e.0)
            .find(|&w| corner(&eb, w) == side)
            .unwrap()
    };
    let mut out: Vec<[u32; 3]> = tris
        .iter()
        .enumerate()
        .filter(|(t, _)| !qa.contains(t) && !qb.contains(t))
        .map(|(_, t)| *t)
        .collect();
    for &(u, v) in &ea {
        // The tube keeps the direction the removed quad gave the edge.
        out.push([u, v, partner(v)]);
        out.push([u, partner(v), partner(u)]);
    }
    let mesh = Mesh::new(p.to_vec(), out).unwrap();
    let s = mesh.stats();
    assert!(
        s.watertight && s.oriented,
        "the fused pair is not closed and oriented: {s:?} {ea:?} {eb:?}"
    );
    mesh
}

/// Relative error of `got` against `want`.
fn rel(got: f64, want: f64) -> f64 {
    ((got - want) / want).abs()
}

/// The domain whose lens centre is nearest `at`.
fn nearest<'a>(d: &'a Decomposition, at: &Vec3) -> &'a lensfit::decompose::Domain {
    d.domains
        .iter()
        .min_by(|x, y| {
            (x.fit.lens.center - at)
                .norm()
                .total_cmp(&(y.fit.lens.center - at).norm())
        })
        .unwrap()
}

/// Every domain's curvatures and thickness within 1% of `spec`.
fn assert_recovers(dom: &lensfit::decompose::Domain, spec: &LensSpec, what: &str) {
    let l = &dom.fit.lens;
    assert_eq!(dom.kind, DomainKind::Lens, "{what}");
    for (name, got, want) in [
        ("rho1", l.rho1, spec.rho1),
        ("rho2", l.rho2, spec.rho2),
        ("thickness", l.thickness, spec.thickness),
    ] {
        assert!(
            rel(got, want) < 0.01,
            "{what}: {name} = {got}, true {want} (off by {:.3}%)",
            100.0 * rel(got, want)
        );
    }
}

const LENS_A: LensSpec = LensSpec {
    rho1: 0.5,
    rho2: -0.25,
    thickness: 0.6,
    aperture: 1.0,
};

const LENS_B: LensSpec = LensSpec {
    rho1: 0.2,
    rho2: -0.9,
    thickness: 0.5,
    aperture: 0.8,
};

#[test]
fn fused_pair_gives_two_lenses() {
    let mesh = fused_pair(&LENS_A, &LENS_B, 0.05);
    let d = decompose(&mesh, &Budget::default()).unwrap();
    for dom in &d.domains {
        eprintln!(
            "{} {:?} faces {} rms {:.4} rho {:.4} {:.4} t {:.4} c {:?}",
            dom.id,
            dom.kind,
            dom.faces.len(),
            dom.error.optical,
            dom.fit.lens.rho1,
            dom.fit.lens.rho2,
            dom.fit.lens.thickness,
            dom.fit.lens.center.as_slice()
        );
    }
    assert_eq!(d.domains.len(), 2);
    let a = nearest(&d, &Vec3::new(-1.025, 0.0, 0.0));
    let b = nearest(&d, &Vec3::new(0.825, 0.0, 0.0));
    assert_ne!(a.id, b.id);
    assert_recovers(a, &LENS_A, "left lens");
    assert_recovers(b, &LENS_B, "right lens");
    assert!(d.meets_budget());
}
