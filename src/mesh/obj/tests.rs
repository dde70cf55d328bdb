//! The OBJ parser's unit tests.

use super::*;
use proptest::prelude::*;

/// `parse_f64` must give exactly what the standard library gives, `None` included.
fn same_as_std(tok: &str) -> std::result::Result<(), String> {
    let ours = parse_f64(tok.as_bytes());
    let std = tok.parse::<f64>().ok();
    let bits = |v: Option<f64>| v.map(|x| if x.is_nan() { u64::MAX } else { x.to_bits() });
    if bits(ours) == bits(std) {
        Ok(())
    } else {
        Err(format!("{tok:?}: {ours:?} vs std {std:?}"))
    }
}

#[test]
fn decimal_edge_cases_match_the_standard_parser() {
    let cases = [
        "0",
        "-0",
        "+0",
        "0.0",
        "-0.0",
        "00",
        "000.000",
        ".5",
        "-.5",
        "+.5",
        "5.",
        "-5.",
        ".",
        "-",
        "+",
        "",
        "e5",
        ".e5",
        "1e",
        "1e+",
        "1e-",
        "1e5",
        "1E5",
        "1e+5",
        "1e-5",
        "-1e-5",
        "1e0",
        "1e-0",
        "0e999",
        "-0e-999",
        "1e22",
        "1e23",
        "1e-22",
        "1e-23",
        "1e-27",
        "1e-28",
        "9007199254740992",
        "9007199254740993",
        "9007199254740994",
        "9007199254740993e-1",
        "4503599627370496.5",
        "4503599627370497.5",
        "2251799813685248.25",
        "2251799813685248.75",
        "1125899906842624.125",
        "1125899906842624.375",
        "9999999999999999999",
        "99999999999999999999",
        "9999999999999999999e-27",
        "18446744073709551615",
        "18446744073709551616",
        "0.1",
        "0.2",
        "0.3",
        "1.1",
        "2.2",
        "3.3",
        "0.0020943947195996774",
        "-0.000013159383543951245",
        "1.2490009027033009e-16",
        "123456789012345678e-20",
        "1.7976931348623157e308",
        "1.7976931348623159e308",
        "1e309",
        "4.9e-324",
        "2.4703282292062327e-324",
        "2.2250738585072014e-308",
        "inf",
        "-inf",
        "+inf",
        "infinity",
        "Infinity",
        "nan",
        "NaN",
        "-nan",
        "1.2.3",
        "1e2e3",
        "0x10",
        "1_0",
        "1,5",
        "١",
        "1e99999999999999999999",
        "1e-99999999999999999999",
        "0.00000000000000000000000000000000000001",
    ];
    for tok in cases {
        same_as_std(tok).unwrap();
    }
}

#[test]
fn fast_digit_steps_match_one_digit_at_a_time() {
    for text in [
        &b"12345678"[..],
        b"1234567x",
        b"0000000009",
        b"9/2",
        b"\xff9999999",
        b"99:99",
        b"/0123456",
        b"8765432109876543210",
    ] {
        let mut fast = 0u64;
        let (n, end) = digit_run(text, 0, &mut fast);
        let digits: Vec<u8> = text
            .iter()
            .take_while(|b| b.is_ascii_digit())
            .copied()
            .collect();
        let slow = digits.iter().fold(0u64, |w, &d| {
            w.wrapping_mul(10).wrapping_add(u64::from(d - b'0'))
        });
        assert_eq!(
            (n, end, fast),
            (digits.len(), digits.len(), slow),
            "{text:?}"
        );
    }
}

/// One OBJ statement from a small grammar of the usual forms and their malformed
/// neighbours.
fn obj_line() -> impl Strategy<Value = String> {
    let number = prop_oneof![
        any::<f64>().prop_map(|v| format!("{v}")),
        any::<f64>().prop_map(|v| format!("{v:e}")),
        (-1e3f64..1e3, 0usize..12).prop_map(|(v, d)| format!("{v:.d$}")),
        "[-+]?[0-9]{0,3}(\\.[0-9]{0,4})?([eE][-+]?[0-9]{1,3})?",
        Just("nan".to_string()),
        Just("inf".to_string()),
        Just("1.2.3".to_string()),
        Just("x".to_string()),
    ];
    let corner = prop_oneof![
        (1u32..12).prop_map(|i| i.to_string()),
        (1u32..12).prop_map(|i| format!("-{i}")),
        (1u32..12).prop_map(|i| format!("+{i}")),
        (1u32..12, 1u32..4).prop_map(|(i, t)| format!("{i}/{t}")),
        (1u32..12, 1u32..4).prop_map(|(i, n)| format!("{i}//{n}")),
        (1u32..12, 1u32..4, 1u32..4).prop_map(|(i, t, n)| format!("{i}/{t}/{n}")),
        (1u32..12, 1u32..4).prop_map(|(i, n)| format!("-{i}//-{n}")),
        Just("0".to_string()),
        Just("1/2/3/4".to_string()),
        Just("99999999999999999999".to_string()),
        Just("1x".to_string()),
        Just("/1".to_string()),
        Just("1/".to_string()),
        Just("1//".to_string()),
    ];
    let sep = prop_oneof![Just(" "), Just("  "), Just("\t"), Just(" \r ")];
    let tail = prop_oneof![
        Just(""),
        Just(" "),
        Just("\r"),
        Just(" # note"),
        Just(" 1.0"),
        Just("#"),
        Just("\\ x"),
    ];
    let coords = (
        prop_oneof![Just("v"), Just("vn"), Just(" v"), Just("\tvn")],
        proptest::collection::vec((sep.clone(), number), 0..5),
        tail.clone(),
    )
        .prop_map(|(kw, xs, tail)| {
            let body: String = xs.into_iter().map(|(s, x)| format!("{s}{x}")).collect();
            format!("{kw}{body}{tail}")
        });
    let face = (
        prop_oneof![Just("f"), Just(" f"), Just("f\t")],
        proptest::collection::vec((sep, corner), 0..6),
        tail,
    )
        .prop_map(|(kw, cs, tail)| {
            let body: String = cs.into_iter().map(|(s, c)| format!("{s}{c}")).collect();
            format!("{kw}{body}{tail}")
        });
    let other = prop_oneof![
        Just(String::new()),
        Just("# comment".to_string()),
        Just("vt 0.5 0.5".to_string()),
        Just("g group".to_string()),
        Just("s off".to_string()),
        Just("usemtl m".to_string()),
        Just("v".to_string()),
        Just("f".to_string()),
        Just("vn".to_string()),
        Just("vx 1 2 3".to_string()),
        Just("\u{1}bad".to_string()),
    ];
    prop_oneof![4 => coords, 4 => face, 1 => other]
}

/// Everything a chunk parse produces (or its error), read in place (`plain`) or
/// through the general line reader; coordinates as bit patterns, so that a `nan`
/// read the same way by both compares equal.
#[allow(clippy::type_complexity)]
fn parse_as(
    text: &[u8],
    plain: bool,
) -> std::result::Result<
    (
        Vec<[u64; 3]>,
        Vec<[u64; 3]>,
        Vec<[u32; 3]>,
        Vec<[u32; 3]>,
        [usize; 2],
    ),
    String,
> {
    let bits = |vs: Vec<Vec3>| -> Vec<[u64; 3]> {
        vs.iter()
            .map(|v| [v.x.to_bits(), v.y.to_bits(), v.z.to_bits()])
            .collect()
    };
    let (_, counts) = count_chunk(text);
    let chunk = Chunk { text, plain };
    let totals = Totals {
        v: counts.v,
        vn: counts.vn,
    };
    let mut positions = vec![Vec3::zeros(); counts.v];
    let mut normals = vec![Vec3::zeros(); counts.vn];
    let mut tris = vec![[0u32; 3]; counts.f];
    let targets = Targets {
        positions: &mut positions,
        normals: &mut normals,
        triangles: &mut tris,
    };
    match parse_chunk(&chunk, &Counts::default(), &totals, targets) {
        Ok(out) => {
            tris.truncate(out.tris);
            tris.extend(out.extra);
            Ok((
                bits(positions),
                bits(normals),
                tris,
                out.tri_vn,
                [out.corners_with_vn, out.corners_without_vn],
            ))
        }
        Err(ChunkError::Line { line, message }) => Err(format!("line {line}: {message}")),
        Err(ChunkError::Index { local_tri, index }) => {
            Err(format!("triangle {local_tri}: index {index}"))
        }
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(2000))]

    #[test]
    fn shortest_and_fixed_decimals_match_the_standard_parser(
        v in any::<f64>(),
        digits in 0usize..25,
    ) {
        for tok in [format!("{v}"), format!("{v:e}"), format!("{v:.digits$}"), format!("{v:.digits$e}")] {
            prop_assert!(same_as_std(&tok).is_ok(), "{}", same_as_std(&tok).unwrap_err());
        }
    }

    #[test]
    fn random_digit_strings_match_the_standard_parser(
        tok in "[-+]?[0-9]{0,21}(\\.[0-9]{0,24})?([eE][-+]?[0-9]{1,3})?",
    ) {
        prop_assert!(same_as_std(&tok).is_ok(), "{}", same_as_std(&tok).unwrap_err());
    }

    #[test]
    fn statements_read_from_the_first_bytes_match_the_keyword(
        line in proptest::collection::vec(prop::sample::select(b"vnf \t\rx1#\x0b".to_vec()), 0..6),
    ) {
        let expected = Statement::of_keyword(keyword(strip_cr(&line)).0);
        prop_assert_eq!(Statement::of_line(&line), expected);
    }

    /// The in-place readers of `v`, `vn` and `f` lines and the general line reader give
    /// the same points, triangles, normal indices and errors.
    #[test]
    fn lines_read_in_place_match_the_general_reader(
        lines in proptest::collection::vec(obj_line(), 0..12),
        crlf in any::<bool>(),
        final_newline in any::<bool>(),
    ) {
        let mut text = lines.join(if crlf { "\r\n" } else { "\n" });
        if final_newline {
            text.push('\n');
        }
        let (chunk, _) = count_chunk(text.as_bytes());
        if chunk.plain {
            prop_assert_eq!(parse_as(text.as_bytes(), true), parse_as(text.as_bytes(), false));
        }
    }
}

#[test]
fn chunks_end_at_lines_and_skip_continuations() {
    let text = b"v 1 2 \\\n3\nv 4 5 6\nf 1 2 3\n";
    for target in 1..text.len() + 2 {
        let ranges = split_chunks(text, target);
        assert_eq!(ranges.first().map(|r| r.0), Some(0));
        assert_eq!(ranges.last().map(|r| r.1), Some(text.len()));
        for w in ranges.windows(2) {
            assert_eq!(w[0].1, w[1].0);
        }
        for &(_, e) in &ranges {
            assert!(e == text.len() || text[e - 1] == b'\n');
            // Never right after the continued first line.
            assert_ne!(e, 8, "target {target}");
        }
    }
}

#[test]
fn continuation_lines_join_and_count() {
    let mut seen = Vec::new();
    let n = for_each_line::<()>(b"a \\\r\nb\\\nc\nd", |i, l| {
        seen.push((i, l.to_vec()));
        Ok(())
    })
    .unwrap();
    assert_eq!(n, 4);
    assert_eq!(seen, vec![(0, b"a  b c".to_vec()), (3, b"d".to_vec())]);
}

#[test]
fn indices_resolve_absolute_and_relative() {
    assert_eq!(resolve(b"1", 0), Ok(0));
    assert_eq!(resolve(b"+7", 0), Ok(6));
    assert_eq!(resolve(b"-1", 5), Ok(4));
    assert_eq!(resolve(b"-5", 5), Ok(0));
    assert!(resolve(b"-6", 5).is_err());
    assert!(resolve(b"0", 5).is_err());
    assert!(resolve(b"-", 5).is_err());
    assert!(resolve(b"1x", 5).is_err());
    assert!(resolve(b"99999999999999999999999", 5).is_err());
}

/// Positions (as bits), normals (as bits), triangles and per-corner normal indices
/// of `bytes` parsed in chunks of about `target` bytes, or the first error (with
/// its file line or file-wide triangle number).
#[allow(clippy::type_complexity)]
fn parse_whole(
    bytes: &[u8],
    target: usize,
) -> std::result::Result<(Vec<[u64; 3]>, Vec<[u64; 3]>, Vec<[u32; 3]>, Vec<[u32; 3]>), String> {
    let bits = |vs: &[Vec3]| -> Vec<[u64; 3]> {
        vs.iter()
            .map(|v| [v.x.to_bits(), v.y.to_bits(), v.z.to_bits()])
            .collect()
    };
    let ranges = split_chunks(bytes, target);
    let (chunks, counts): (Vec<Chunk<'_>>, Vec<Counts>) = ranges
        .iter()
        .map(|&(s, e)| count_chunk(&bytes[s..e]))
        .unzip();
    let mut before = Counts::default();
    let totals = Totals {
        v: counts.iter().map(|c| c.v).sum(),
        vn: counts.iter().map(|c| c.vn).sum(),
    };
    let (mut ps, mut ns, mut ts, mut tvn) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    for (chunk, c) in chunks.iter().zip(&counts) {
        let mut p = vec![Vec3::zeros(); c.v];
        let mut n = vec![Vec3::zeros(); c.vn];
        let mut t = vec![[0u32; 3]; c.f];
        let targets = Targets {
            positions: &mut p,
            normals: &mut n,
            triangles: &mut t,
        };
        let out = match parse_chunk(chunk, &before, &totals, targets) {
            Ok(out) => out,
            Err(ChunkError::Line { line, message }) => {
                return Err(format!("line {line}: {message}"));
            }
            Err(ChunkError::Index { local_tri, index }) => {
                return Err(format!("triangle {}: index {index}", ts.len() + local_tri));
            }
        };
        t.truncate(out.tris);
        t.extend(out.extra);
        ps.extend(bits(&p));
        ns.extend(bits(&n));
        ts.extend(t);
        tvn.extend(out.tri_vn);
        before.lines += c.lines;
        before.v += c.v;
        before.vn += c.vn;
        before.f += c.f;
    }
    Ok((ps, ns, ts, tvn))
}

/// Continued lines (also across where a chunk would end), CRLF, comments, n-gons,
/// relative and absolute indices with normals: every chunk size gives what one
/// chunk gives, which is the hand-resolved mesh.
#[test]
fn chunked_files_with_continuations_match_one_chunk() {
    let text = concat!(
        "# header \\ inside\r\n",
        "v 0 0 0\r\n",
        "v 1 0 \\\r\n",
        "0\r\n",
        "v 1 1 0 # corner \\ not a continuation\n",
        "v 0 1 0\n",
        "vn 0 0 1\n",
        "f -4//1 -3//1 \\\n",
        "-2//1 \\\n",
        "-1//1\n",
        "v 2 0 0\n",
        "v 2 1 0 \\\n",
        "\n",
        "f 2//1 5//1 6//1 3//1\r\n",
        "f -1//-1 -4//1 \\\n",
        "2//1",
    );
    let bytes = text.as_bytes();
    let one = parse_whole(bytes, usize::MAX).unwrap();
    let p = |x: f64, y: f64| [x.to_bits(), y.to_bits(), 0f64.to_bits()];
    assert_eq!(
        one.0,
        vec![
            p(0., 0.),
            p(1., 0.),
            p(1., 1.),
            p(0., 1.),
            p(2., 0.),
            p(2., 1.)
        ]
    );
    assert_eq!(
        one.1,
        vec![[0f64.to_bits(), 0f64.to_bits(), 1f64.to_bits()]]
    );
    assert_eq!(
        one.2,
        vec![[0, 1, 2], [0, 2, 3], [1, 4, 5], [1, 5, 2], [5, 2, 1]]
    );
    assert_eq!(one.3, vec![[0, 0, 0]; 5]);
    for target in 1..bytes.len() + 2 {
        assert_eq!(
            parse_whole(bytes, target),
            Ok(one.clone()),
            "target {target}"
        );
    }
    // An error names the same file line whatever the chunking.
    let bad = format!(
        "{text}
v 1 \
2 x
"
    );
    let err = parse_whole(bad.as_bytes(), usize::MAX).unwrap_err();
    assert!(err.starts_with("line 17:"), "{err}");
    for target in 1..bad.len() + 2 {
        assert_eq!(parse_whole(bad.as_bytes(), target), Err(err.clone()));
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(300))]

    /// Random statements, some continued over several physical lines, cut into random
    /// chunks: the same mesh, or the same error, as one chunk.
    #[test]
    fn random_chunking_matches_one_chunk(
        lines in proptest::collection::vec((obj_line(), 0usize..3), 1..24),
        crlf in any::<bool>(),
        target in 1usize..200,
    ) {
        let eol = if crlf { "\r\n" } else { "\n" };
        let mut text = String::new();
        for (line, breaks) in &lines {
            // Continue the line after its first `breaks` spaces.
            let mut rest = line.as_str();
            for _ in 0..*breaks {
                if let Some(i) = rest.find(' ') {
                    text.push_str(&rest[..i]);
                    text.push_str(" \\");
                    text.push_str(eol);
                    rest = &rest[i + 1..];
                }
            }
            text.push_str(rest);
            text.push_str(eol);
        }
        let bytes = text.as_bytes();
        prop_assert_eq!(parse_whole(bytes, target), parse_whole(bytes, usize::MAX));
    }
}

/// The chunk size follows the number of threads; the mesh does not.
#[test]
fn loads_are_identical_on_any_number_of_threads() {
    let spec = crate::mesh::r#gen::LensSpec {
        rho1: 0.5,
        rho2: -0.4,
        thickness: 0.7,
        aperture: 1.0,
    };
    let text = write_obj(&crate::mesh::r#gen::lens(&spec, 40, 400).unwrap());
    // Several chunks of at least MIN_CHUNK bytes on one thread already.
    assert!(text.len() > 4 * MIN_CHUNK);
    let on = |threads: usize| {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        let mesh = pool
            .install(|| load_bytes(text.as_bytes(), &LoadLimits::UNLIMITED))
            .unwrap();
        let bits: Vec<[u64; 3]> = mesh
            .positions()
            .iter()
            .map(|p| [p.x.to_bits(), p.y.to_bits(), p.z.to_bits()])
            .collect();
        (bits, mesh.triangles().to_vec())
    };
    let one = on(1);
    assert!(one.1.len() > 2 * 40 * 400 * 2);
    for threads in [2, 3, 8] {
        assert_eq!(on(threads), one, "{threads} threads");
    }
}

#[test]
fn parallel_chunks_match_one_chunk() {
    // Relative indices across chunk boundaries resolve the same as in one piece.
    let mut text = String::new();
    for i in 0..3000 {
        let x = f64::from(i) * 0.001;
        text.push_str(&format!(
            "v {x} {} 0\nv {x} 0 1\nv 0 {x} 2\nf -3 -2 -1\n",
            x * x
        ));
    }
    let bytes = text.as_bytes();
    let one = parse_whole(bytes, usize::MAX).unwrap();
    let many = parse_whole(bytes, 100).unwrap();
    assert_eq!(one, many);
    assert_eq!(one.2.len(), 3000);
    assert_eq!(one.2[2999], [8997, 8998, 8999]);
}
