//! The hand-written header `include/transmotion.h` matches the library: every
//! function prototype (name, return type, parameter types), every enum value
//! and every struct field there is the one `capi/src/lib.rs` defines, and the
//! built shared library exports every function.
//!
//! Both files are parsed with a small purpose-made reader (the header is
//! plain C with one declaration per statement; the Rust side is rustfmt'ed
//! `extern "C" fn` items), and Rust types are mapped to C by the ABI's rules
//! (`usize` = `size_t`, `*const T` = `const T*`, ...).

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::process::Command;

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn read(rel: &str) -> String {
    let path = root().join(rel);
    std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// C source without comments and preprocessor lines.
fn strip_c(src: &str) -> String {
    let mut out = String::new();
    let mut rest = src;
    while !rest.is_empty() {
        if let Some(r) = rest.strip_prefix("/*") {
            rest = &r[r.find("*/").expect("unterminated comment") + 2..];
            out.push(' ');
        } else if let Some(r) = rest.strip_prefix("//") {
            rest = &r[r.find('\n').unwrap_or(r.len())..];
        } else {
            let c = rest.chars().next().unwrap();
            out.push(c);
            rest = &rest[c.len_utf8()..];
        }
    }
    out.lines()
        .filter(|l| !l.trim_start().starts_with('#'))
        .collect::<Vec<_>>()
        .join("\n")
        .replace("extern \"C\" {", "")
}

/// `const float *  xy` -> `const float*` (a declaration without its name).
fn c_type_of_param(decl: &str) -> String {
    let decl = normalise_c(decl);
    if decl == "void" {
        return decl;
    }
    // Drop the trailing identifier (the parameter name).
    let cut = decl
        .rfind(|c: char| !(c.is_alphanumeric() || c == '_'))
        .map(|i| i + 1)
        .unwrap_or(0);
    normalise_c(&decl[..cut])
}

fn normalise_c(s: &str) -> String {
    let s = s.split_whitespace().collect::<Vec<_>>().join(" ");
    s.replace(" *", "*").replace("* ", "*").trim().to_string()
}

type Signature = (String, Vec<String>); // (return type, parameter types)

fn header_functions(header: &str) -> BTreeMap<String, Signature> {
    let code = strip_c(header);
    let mut out = BTreeMap::new();
    for stmt in code.split(';') {
        let stmt = stmt.trim().trim_start_matches('}').trim();
        if stmt.is_empty() || stmt.starts_with("typedef") || !stmt.contains('(') {
            continue;
        }
        let open = stmt.find('(').unwrap();
        let close = stmt.rfind(')').expect("prototype without `)`");
        let head = normalise_c(&stmt[..open]);
        let cut = head
            .rfind(|c: char| !(c.is_alphanumeric() || c == '_'))
            .map(|i| i + 1)
            .unwrap_or(0);
        let (ret, name) = (normalise_c(&head[..cut]), head[cut..].to_string());
        let params: Vec<String> = stmt[open + 1..close]
            .split(',')
            .map(c_type_of_param)
            .filter(|p| p != "void")
            .collect();
        assert!(
            out.insert(name.clone(), (ret, params)).is_none(),
            "{name} declared twice"
        );
    }
    out
}

/// Rust FFI type -> the C type the header must use.
fn c_type_of_rust(t: &str) -> String {
    let t = t.trim();
    if let Some(inner) = t.strip_prefix("*mut ") {
        return format!("{}*", c_type_of_rust(inner));
    }
    if let Some(inner) = t.strip_prefix("*const ") {
        let c = c_type_of_rust(inner);
        return if c.ends_with('*') {
            format!("{c} const*")
        } else {
            format!("const {c}*")
        };
    }
    match t {
        "usize" => "size_t",
        "u8" => "uint8_t",
        "u32" => "uint32_t",
        "f32" => "float",
        "f64" => "double",
        "u64" => "uint64_t",
        "c_char" => "char",
        "c_int" => "int",
        "()" => "void",
        other if other.starts_with("tm_") => other,
        other => panic!("no C mapping for Rust type `{other}`"),
    }
    .to_string()
}

fn rust_functions(src: &str) -> BTreeMap<String, Signature> {
    let mut out = BTreeMap::new();
    for (at, _) in src.match_indices("pub extern \"C\" fn ") {
        rust_fn(src, at + "pub extern \"C\" fn ".len(), &mut out);
    }
    for (at, _) in src.match_indices("pub unsafe extern \"C\" fn ") {
        rust_fn(src, at + "pub unsafe extern \"C\" fn ".len(), &mut out);
    }
    out
}

fn rust_fn(src: &str, start: usize, out: &mut BTreeMap<String, Signature>) {
    let rest = &src[start..];
    let open = rest.find('(').unwrap();
    let name = rest[..open].trim().to_string();
    let close = rest.find(')').unwrap();
    let params = rest[open + 1..close]
        .split(',')
        .filter(|p| !p.trim().is_empty())
        .map(|p| c_type_of_rust(p.split_once(':').expect("param without type").1))
        .collect();
    let body = rest.find('{').unwrap();
    let ret = match rest[close + 1..body].trim().strip_prefix("->") {
        Some(r) => c_type_of_rust(r),
        None => "void".into(),
    };
    out.insert(name, (ret, params));
}

/// `NAME = value` pairs of a C `typedef enum name {...} name;`.
fn header_enum(header: &str, name: &str) -> Vec<(String, i64)> {
    let code = strip_c(header);
    let start = code
        .find(&format!("typedef enum {name} {{"))
        .unwrap_or_else(|| panic!("header has no enum {name}"));
    let body = &code[start..];
    let body = &body[body.find('{').unwrap() + 1..body.find('}').unwrap()];
    parse_assignments(body)
}

fn rust_enum(src: &str, name: &str) -> Vec<(String, i64)> {
    let start = src
        .find(&format!("pub enum {name} {{"))
        .unwrap_or_else(|| panic!("lib.rs has no enum {name}"));
    let body = &src[start..];
    let body = &body[body.find('{').unwrap() + 1..body.find('}').unwrap()];
    parse_assignments(body)
}

fn parse_assignments(body: &str) -> Vec<(String, i64)> {
    body.split(',')
        .filter(|e| !e.trim().is_empty())
        .map(|e| {
            let (k, v) = e.split_once('=').expect("enum value without `=`");
            (k.trim().to_string(), v.trim().parse().expect("enum value"))
        })
        .collect()
}

/// `(type, field)` of a C `typedef struct name {...} name;`.
fn header_struct(header: &str, name: &str) -> Vec<(String, String)> {
    let code = strip_c(header);
    let start = code
        .find(&format!("typedef struct {name} {{"))
        .unwrap_or_else(|| panic!("header has no struct {name}"));
    let body = &code[start..];
    let body = &body[body.find('{').unwrap() + 1..body.find('}').unwrap()];
    body.split(';')
        .filter(|f| !f.trim().is_empty())
        .map(|f| {
            // `const double* box_3d` -> ("const double*", "box_3d"): the
            // field's type as a parameter's, then its name.
            let f = normalise_c(f);
            let cut = f
                .rfind(|c: char| !(c.is_alphanumeric() || c == '_'))
                .map(|i| i + 1)
                .expect("field");
            (c_type_of_param(&f), f[cut..].to_string())
        })
        .collect()
}

fn rust_struct(src: &str, name: &str) -> Vec<(String, String)> {
    let start = src
        .find(&format!("pub struct {name} {{"))
        .unwrap_or_else(|| panic!("lib.rs has no struct {name}"));
    let body = &src[start..];
    let body = &body[body.find('{').unwrap() + 1..body.find('}').unwrap()];
    body.split(',')
        .filter(|f| !f.trim().is_empty())
        .map(|f| {
            let (n, t) = f.split_once(':').expect("field");
            (
                c_type_of_rust(t),
                n.trim().trim_start_matches("pub ").to_string(),
            )
        })
        .collect()
}

/// Every source file of the C API (`capi/src/*.rs`), concatenated.
fn library_sources() -> String {
    let dir = root().join("capi/src");
    let mut files: Vec<_> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "rs"))
        .collect();
    files.sort();
    assert!(files.len() >= 2, "{}: {files:?}", dir.display());
    files
        .iter()
        .map(|p| std::fs::read_to_string(p).unwrap())
        .collect::<Vec<_>>()
        .join("\n")
}

#[test]
fn header_prototypes_match_the_library() {
    let header = read("include/transmotion.h");
    let src = library_sources();
    let c = header_functions(&header);
    let rust = rust_functions(&src);
    assert!(
        rust.len() >= 40,
        "found only {} extern fns in lib.rs",
        rust.len()
    );
    // The float64 world-coordinate entry points and the tracker are there
    // (in their own module file: every capi/src file is read).
    for name in [
        "tm_scene_set_trajectory_f64",
        "tm_scene_set_pose_3d_f64",
        "tm_predict_f64",
        "tm_predict_agent_f64",
        "tm_predict_all_f64",
        "tm_predict_with_attention_f64",
        "tm_tracker_new",
        "tm_tracker_new_at_rate",
        "tm_tracker_free",
        "tm_tracker_clear",
        "tm_tracker_dt",
        "tm_tracker_observe",
        "tm_tracker_observe_boxes",
        "tm_tracker_observe_cues",
        "tm_tracker_frame_tracks",
        "tm_tracker_predict",
    ] {
        assert!(rust.contains_key(name), "{name} is not defined in capi/src");
        assert!(c.contains_key(name), "{name} is not declared in the header");
    }
    let mut problems = Vec::new();
    for (name, sig) in &rust {
        match c.get(name) {
            None => problems.push(format!(
                "{name}: defined in lib.rs, not declared in the header"
            )),
            Some(h) if h != sig => problems.push(format!(
                "{name}: header {} ({}), lib.rs {} ({})",
                h.0,
                h.1.join(", "),
                sig.0,
                sig.1.join(", ")
            )),
            Some(_) => {}
        }
    }
    for name in c.keys().filter(|n| !rust.contains_key(*n)) {
        problems.push(format!(
            "{name}: declared in the header, not defined in lib.rs"
        ));
    }
    assert!(
        problems.is_empty(),
        "header mismatch:\n{}",
        problems.join("\n")
    );
}

#[test]
fn header_enums_and_structs_match_the_library() {
    let header = read("include/transmotion.h");
    let src = library_sources();
    for name in ["tm_status", "tm_cue"] {
        assert_eq!(
            header_enum(&header, name),
            rust_enum(&src, name),
            "enum {name}"
        );
    }
    for name in ["tm_model_info", "tm_attention_shape", "tm_frame_cues"] {
        assert_eq!(
            header_struct(&header, name),
            rust_struct(&src, name),
            "struct {name}"
        );
    }
}

#[test]
fn shared_library_exports_every_function() {
    let header = read("include/transmotion.h");
    let lib = library_dir().join("libtransmotion_capi.so");
    let nm = Command::new("nm")
        .args(["-D", "--defined-only"])
        .arg(&lib)
        .output()
        .expect("run nm");
    assert!(
        nm.status.success(),
        "nm {}: {}",
        lib.display(),
        String::from_utf8_lossy(&nm.stderr)
    );
    let symbols = String::from_utf8_lossy(&nm.stdout);
    let exported: Vec<&str> = symbols
        .lines()
        .filter_map(|l| l.split_whitespace().nth(2))
        .collect();
    for name in header_functions(&header).keys() {
        assert!(
            exported.contains(&name.as_str()),
            "{} does not export {name}",
            lib.display()
        );
    }
}

/// `target/<profile>/deps`: this crate's cdylib and staticlib from this very
/// build (the copies in `target/<profile>` are refreshed by `cargo build`, not
/// by `cargo test`, so they can be stale).
pub fn library_dir() -> PathBuf {
    let exe = std::env::current_exe().unwrap();
    exe.parent().unwrap().to_path_buf()
}
