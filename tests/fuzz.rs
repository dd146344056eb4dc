//! Bounded fuzzing of what users and files control (issue 13): config TOML, the CLI's numeric
//! arguments, the safetensors and `.pth` readers and `state.json`. Each property asserts that
//! the code answers `Ok` or a typed error: a panic fails the case, and an allocation abort
//! would kill the test binary.
//!
//! `cargo test --release --test fuzz` runs a few dozen cases per property (seconds); for a
//! longer search run
//!
//! ```text
//! NEURAL_OC_FUZZ_CASES=5000 cargo test --release --test fuzz
//! ```
//!
//! (proptest prints the smallest failing input it finds.)

mod common;
use common::{reference_file, temp_dir};

use std::collections::BTreeMap;
use std::io::{Read, Write};
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use clap::Parser;
use proptest::prelude::*;

use neural_oc::config::RunConfig;
use neural_oc::device::device_by_name;
use neural_oc::interop::{
    ImportOptions, imported_config, read_pth, read_safetensors, settings_from_pickle,
    write_safetensors,
};
use neural_oc::train::{RunDir, Trainer, budget};

/// Cases per property: `NEURAL_OC_FUZZ_CASES`, else 200.
fn config() -> ProptestConfig {
    let cases = std::env::var("NEURAL_OC_FUZZ_CASES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(200);
    ProptestConfig {
        cases,
        failure_persistence: None,
        ..ProptestConfig::default()
    }
}

/// A TOML value of any kind, biased to the edges of the numeric ranges.
fn toml_value() -> impl Strategy<Value = String> {
    prop_oneof![
        any::<i64>().prop_map(|v| v.to_string()),
        prop_oneof![
            Just(0i128),
            Just(1),
            Just(-1),
            Just(i64::MAX as i128),
            Just(u64::MAX as i128),
            Just(1 << 40),
        ]
        .prop_map(|v| v.to_string()),
        any::<f64>().prop_map(|v| format!("{v:?}")),
        prop_oneof![
            Just("nan"),
            Just("inf"),
            Just("-inf"),
            Just("1e308"),
            Just("-0.0")
        ]
        .prop_map(String::from),
        "[a-z]{0,6}".prop_map(|s| format!("\"{s}\"")),
        any::<bool>().prop_map(|b| b.to_string()),
        prop::collection::vec(any::<f32>(), 0..5).prop_map(|v| format!("{v:?}")),
        Just("{ a = 1 }".to_string()),
    ]
}

/// The shipped corridor config with some values replaced, some lines dropped, and sometimes a
/// stray line.
fn config_text() -> impl Strategy<Value = String> {
    let base = RunConfig::default_corridor().to_toml();
    let lines: Vec<String> = base.lines().map(str::to_string).collect();
    let n = lines.len();
    (
        prop::collection::vec((0..n, toml_value()), 0..6),
        prop::collection::vec(0..n, 0..3),
        prop::option::of("[a-z_]{1,8} = [0-9]{1,3}|\\[[a-z]{1,6}\\]|[ -~]{0,12}"),
    )
        .prop_map(move |(replace, drop, stray)| {
            let mut lines = lines.clone();
            for (i, value) in replace {
                if let Some((key, _)) = lines[i].split_once(" = ") {
                    lines[i] = format!("{key} = {value}");
                }
            }
            for i in drop {
                lines[i].clear();
            }
            if let Some(s) = stray {
                lines.push(s);
            }
            lines.join("\n")
        })
}

proptest! {
    #![proptest_config(config())]

    #[test]
    fn any_config_is_ok_or_a_typed_error(text in config_text()) {
        if let Ok(config) = RunConfig::from_toml(&text, "fuzz.toml") {
            // What `train` does next, up to the first allocation of the run's size.
            let d = config.problem.dim.unwrap_or(4);
            if budget::check_training(&config, d, "fuzz.toml").is_ok() {
                let _ = neural_oc::problem::build_problem(&config.problem_spec());
            }
            // The resolved config reads back as itself.
            let again = RunConfig::from_toml(&config.to_toml(), "resolved");
            prop_assert_eq!(again.ok(), Some(config));
        }
    }
}

/// A number as a user might type it: digits, signs, exponents, huge and odd values.
fn number_text() -> impl Strategy<Value = String> {
    prop_oneof![
        any::<u64>().prop_map(|v| v.to_string()),
        any::<i64>().prop_map(|v| v.to_string()),
        any::<f32>().prop_map(|v| v.to_string()),
        (1u32..400).prop_map(|e| format!("1e{e}")),
        prop_oneof![
            Just("NaN"),
            Just("inf"),
            Just("-0"),
            Just(""),
            Just("0x10"),
            Just(" 3")
        ]
        .prop_map(String::from),
        "[0-9.eE+-]{1,8}",
    ]
}

/// `--nt` values: small ones run, huge ones must be refused by the budget; the range between
/// is valid but slow and is left out.
fn nt_text() -> impl Strategy<Value = String> {
    prop_oneof![
        (1usize..64).prop_map(|v| v.to_string()),
        (1u64 << 45..=u64::MAX).prop_map(|v| v.to_string()),
        Just("0".to_string()),
        Just("-1".to_string()),
        number_text().prop_filter("not a mid-sized count", |s| {
            s.parse::<u64>()
                .map_or(true, |v| !(64..1 << 45).contains(&v))
        }),
    ]
}

fn parse(args: &[String]) -> Option<neural_oc::cli::Cli> {
    neural_oc::cli::Cli::try_parse_from(args).ok()
}

proptest! {
    #![proptest_config(config())]

    #[test]
    fn eval_numbers_are_ok_or_a_typed_error(
        nt in nt_text(),
        x0 in prop::option::of(prop::collection::vec(number_text(), 0..6)),
        shock in prop::option::of((number_text(), prop::collection::vec(number_text(), 4))),
    ) {
        let mut args: Vec<String> = ["neural-oc", "eval", "--checkpoint", "checkpoints/corridor", "--json"]
            .map(String::from)
            .to_vec();
        args.extend(["--nt".to_string(), nt]);
        if let Some(x0) = x0 {
            args.extend(["--x0".to_string(), x0.join(",")]);
        }
        if let Some((t, xi)) = shock {
            args.extend(["--shock".to_string(), format!("{t}:{}", xi.join(","))]);
        }
        if let Some(cli) = parse(&args) {
            let _ = neural_oc::cli::run(cli);
        }
    }

    #[test]
    fn train_numbers_are_ok_or_a_typed_error(iters in number_text(), seed in number_text()) {
        let args: Vec<String> = ["neural-oc", "train", "--iters", &iters, "--seed", &seed]
            .map(String::from)
            .to_vec();
        if let Some(neural_oc::cli::Cli { command: neural_oc::cli::Command::Train(a) }) = parse(&args) {
            let mut c = RunConfig::default_corridor();
            c.train.iters = a.iters.unwrap_or(c.train.iters);
            c.train.seed = a.seed.unwrap_or(c.train.seed);
            if c.resolve("command line").is_ok() {
                prop_assert!(budget::check_training(&c, 4, "command line").is_ok());
            }
        }
    }
}

/// The keys of a NeuralOC Φ, and a few foreign ones.
const KEYS: [&str; 9] = [
    "A",
    "c.weight",
    "c.bias",
    "w.weight",
    "N.layers.0.weight",
    "N.layers.0.bias",
    "N.layers.1.weight",
    "N.layers.1.bias",
    "junk",
];

/// A safetensors file built field by field: a header of tensors with chosen dtypes, shapes
/// and offsets (consistent or not), metadata, and a data section of a chosen length.
fn safetensors_bytes() -> impl Strategy<Value = Vec<u8>> {
    let dtype = prop_oneof![
        Just("F32"),
        Just("F64"),
        Just("I64"),
        Just("BF16"),
        Just("XX")
    ];
    let dims = prop_oneof![0usize..6, Just(1 << 31), Just(usize::MAX)];
    let tensor = (
        prop::sample::select(KEYS.to_vec()),
        dtype,
        prop::collection::vec(dims, 0..3),
        any::<bool>(),
        (0usize..64, 0usize..64),
    );
    let setting = (
        prop::sample::select(vec!["data", "m", "nTh", "alph", "nt", "nt_val", "n_train"]),
        prop_oneof![
            Just("softcorridor".to_string()),
            Just("[100.0, 10000.0, 300.0, 0.02, 0.02, 0.02]".to_string()),
            number_text(),
        ],
    );
    (
        prop::collection::vec(tensor, 0..9),
        prop::collection::vec(setting, 0..6),
        0usize..256,
        prop::option::of(any::<u64>()),
    )
        .prop_map(|(tensors, settings, data_len, header_len)| {
            let mut header = serde_json::Map::new();
            let mut offset = 0usize;
            for (key, dtype, shape, consistent, (a, b)) in tensors {
                let size = if dtype == "F64" || dtype == "I64" {
                    8
                } else {
                    4
                };
                let bytes = shape
                    .iter()
                    .try_fold(size, |acc: usize, d| acc.checked_mul(*d))
                    .unwrap_or(usize::MAX);
                let offsets = if consistent && bytes < 4096 {
                    let o = [offset, offset + bytes];
                    offset += bytes;
                    o
                } else {
                    [a, b]
                };
                header.insert(
                    key.to_string(),
                    serde_json::json!({ "dtype": dtype, "shape": shape, "data_offsets": offsets }),
                );
            }
            let meta: BTreeMap<_, _> = settings.into_iter().collect();
            header.insert("__metadata__".into(), serde_json::json!(meta));
            let json = serde_json::to_vec(&header).expect("a header");
            let mut out = header_len
                .unwrap_or(json.len() as u64)
                .to_le_bytes()
                .to_vec();
            out.extend(json);
            out.extend((0..offset.max(data_len)).map(|i| (i % 251) as u8));
            out
        })
}

/// What `import` does with a file once read: Φ's shape, Φ, and the config to train it with.
fn use_reference(path: &Path, model: neural_oc::Result<neural_oc::interop::ReferenceModel>) {
    let Ok(model) = model else { return };
    let device = device_by_name("ndarray").expect("ndarray");
    if let Ok(shape) = model.value_fn_config() {
        let _ = model.to_value_fn(shape, &device);
    }
    let options = ImportOptions {
        problem: Some("corridor".into()),
        multipliers: None,
    };
    if let Ok(config) = imported_config(&model, &options) {
        let _ = budget::check_training(&config, 4, &path.display().to_string());
    }
}

/// Flips, inserts and cuts bytes of `bytes` at the given positions.
fn mutate(mut bytes: Vec<u8>, edits: &[(usize, u8, u8)]) -> Vec<u8> {
    for &(at, op, value) in edits {
        if bytes.is_empty() {
            break;
        }
        let i = at % bytes.len();
        match op % 4 {
            0 => bytes[i] ^= value | 1,
            1 => bytes.insert(i, value),
            2 => bytes.truncate(i),
            _ => bytes[i] = value,
        }
    }
    bytes
}

fn edits() -> impl Strategy<Value = Vec<(usize, u8, u8)>> {
    prop::collection::vec((any::<usize>(), any::<u8>(), any::<u8>()), 1..8)
}

/// A temp file for one case.
fn case_file(name: &str, bytes: &[u8]) -> PathBuf {
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    let dir = DIR.get_or_init(|| temp_dir("cases"));
    let path = dir.join(name);
    std::fs::write(&path, bytes).expect("write a case");
    path
}

proptest! {
    #![proptest_config(config())]

    #[test]
    fn built_safetensors_files_are_ok_or_a_typed_error(bytes in safetensors_bytes()) {
        let path = case_file("built.safetensors", &bytes);
        use_reference(&path, read_safetensors(&path));
    }

    #[test]
    fn mutated_safetensors_files_are_ok_or_a_typed_error(edits in edits()) {
        let Some(seed) = reference_file("softcorridor.safetensors") else { return Ok(()) };
        let bytes = mutate(std::fs::read(seed).unwrap(), &edits);
        let path = case_file("mutated.safetensors", &bytes);
        use_reference(&path, read_safetensors(&path));
    }
}

/// The entries of a zip file, in order.
fn unzip(bytes: &[u8]) -> Vec<(String, Vec<u8>)> {
    let mut archive = zip::ZipArchive::new(std::io::Cursor::new(bytes)).expect("a zip");
    (0..archive.len())
        .map(|i| {
            let mut entry = archive.by_index(i).expect("an entry");
            let mut data = Vec::new();
            entry.read_to_end(&mut data).expect("read an entry");
            (entry.name().expect("a name").to_string(), data)
        })
        .collect()
}

fn rezip(entries: &[(String, Vec<u8>)]) -> Vec<u8> {
    let mut out = zip::ZipWriter::new(std::io::Cursor::new(Vec::new()));
    let options =
        zip::write::SimpleFileOptions::default().compression_method(zip::CompressionMethod::Stored);
    for (name, data) in entries {
        out.start_file(name.as_str(), options)
            .expect("start an entry");
        out.write_all(data).expect("write an entry");
    }
    out.finish().expect("finish the zip").into_inner()
}

/// Pickle opcodes and short arguments, so that a random program gets past the first byte.
fn pickle_bytes() -> impl Strategy<Value = Vec<u8>> {
    let op = prop_oneof![
        prop::sample::select(b"\x80\x02}(]qX\x8c\x94KJMGNe.ubsat)\x85\x86\x87h\x85cR0".to_vec())
            .prop_map(|b| vec![b]),
        (any::<u8>(), "[a-z]{0,5}").prop_map(|(n, s)| {
            let mut v = vec![b'X', s.len() as u8, 0, 0, 0];
            v.extend(s.bytes());
            v.push(n);
            v
        }),
        prop::collection::vec(any::<u8>(), 1..4),
    ];
    prop::collection::vec(op, 0..40).prop_map(|ops| ops.concat())
}

proptest! {
    #![proptest_config(config())]

    #[test]
    fn any_pickle_is_ok_or_a_typed_error(bytes in pickle_bytes()) {
        let _ = settings_from_pickle(&bytes);
    }

    #[test]
    fn mutated_pth_files_are_ok_or_a_typed_error(
        which in 0usize..3,
        edits in edits(),
        pickle in pickle_bytes(),
    ) {
        let Some(seed) = reference_file("softcorridor.pth") else { return Ok(()) };
        let mut entries = unzip(&std::fs::read(seed).unwrap());
        let bytes = match which {
            // The zip kept, its pickle mutated or replaced, or one storage cut.
            0 => {
                let pkl = entries.iter_mut().find(|(n, _)| n.ends_with("data.pkl")).unwrap();
                pkl.1 = mutate(std::mem::take(&mut pkl.1), &edits);
                rezip(&entries)
            }
            1 => {
                let pkl = entries.iter_mut().find(|(n, _)| n.ends_with("data.pkl")).unwrap();
                pkl.1 = pickle;
                rezip(&entries)
            }
            _ => {
                let (_, data) = entries.iter_mut().find(|(n, _)| n.contains("/data/")).unwrap();
                let keep = edits[0].0 % (data.len() + 1);
                data.truncate(keep);
                rezip(&entries)
            }
        };
        let path = case_file("mutated.pth", &bytes);
        use_reference(&path, read_pth(&path));
    }
}

/// A run directory with a committed checkpoint at iteration 3, shared by the cases.
fn run_dir() -> &'static Path {
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    DIR.get_or_init(|| {
        let dir = temp_dir("state-run");
        let toml = common::small_config_toml(3, 3);
        let config = RunConfig::from_toml(&toml, "small").unwrap();
        neural_oc::train::checkpoint::save_config(&config, &dir).unwrap();
        let device = device_by_name("ndarray").unwrap();
        let mut trainer = Trainer::new(config, &device).unwrap();
        trainer.run(&mut []).unwrap();
        trainer.save_checkpoint(&dir).unwrap();
        dir
    })
}

/// A `state.json` built field by field, each field sometimes missing, of the wrong type or
/// out of range, sometimes with an extra key.
fn state_json() -> impl Strategy<Value = String> {
    let number = prop_oneof![
        (0u64..6).prop_map(serde_json::Value::from),
        any::<u64>().prop_map(serde_json::Value::from),
        any::<i64>().prop_map(serde_json::Value::from),
        any::<f64>().prop_map(|v| serde_json::json!(v)),
        Just(serde_json::Value::Null),
        "[a-z]{0,4}".prop_map(serde_json::Value::from),
    ];
    let name = prop_oneof![
        Just("ckpt-000003".to_string()),
        (0u64..10).prop_map(|i| format!("ckpt-{i:06}")),
        Just("../ckpt-000003".to_string()),
        Just("/etc".to_string()),
        Just("ckpt-000003/../../x".to_string()),
        "[ -~]{0,12}",
    ];
    (
        prop::option::of(number.clone()),
        prop::option::of(number.clone()),
        prop::option::of(name),
        prop::option::of(number.clone()),
        prop::option::of(number),
        prop::option::of("[a-z]{0,4}"),
        any::<bool>(),
    )
        .prop_map(
            |(format, iteration, checkpoint, best_val, best_iteration, origin, extra)| {
                let mut state = serde_json::Map::new();
                let mut put = |k: &str, v: Option<serde_json::Value>| {
                    if let Some(v) = v {
                        state.insert(k.to_string(), v);
                    }
                };
                put("format", format);
                put("iteration", iteration);
                put("checkpoint", checkpoint.map(serde_json::Value::from));
                put("best_val", best_val);
                put("best_iteration", best_iteration);
                put("origin", origin.map(serde_json::Value::from));
                if extra {
                    put("extra", Some(serde_json::Value::Bool(true)));
                }
                serde_json::Value::Object(state).to_string()
            },
        )
}

proptest! {
    #![proptest_config(config())]

    #[test]
    fn any_state_json_is_ok_or_a_typed_error(text in state_json(), edits in edits(), raw in any::<bool>()) {
        let dir = run_dir();
        prop_assert!(RunDir::open(dir).is_ok(), "the unfuzzed run directory opens");
        let text = if raw { mutate(text.into_bytes(), &edits) } else { text.into_bytes() };
        let path = dir.join("state.json");
        let good = std::fs::read(&path).unwrap();
        std::fs::write(&path, &text).unwrap();
        let device = device_by_name("ndarray").unwrap();
        let opened = RunDir::open(dir);
        if let Ok(run) = &opened {
            // Only the run's own checkpoint folder can be read.
            prop_assert_eq!(&run.state.checkpoint, "ckpt-000003");
            let _ = run.best_model(&device);
            let _ = run.last_model(&device);
        }
        std::fs::write(&path, good).unwrap();
    }
}

#[test]
fn the_seeds_of_the_fuzzers_are_valid_inputs() {
    // A fuzzer whose seeds are all rejected explores nothing: the unmutated inputs pass.
    let config = RunConfig::from_toml(&RunConfig::default_corridor().to_toml(), "base");
    assert!(config.is_ok());
    if let Some(seed) = reference_file("softcorridor.safetensors") {
        let model = read_safetensors(&seed).expect("the seed reads");
        let path = temp_dir("seeds").join("rewritten.safetensors");
        write_safetensors(&path, &model.tensors, &model.settings).unwrap();
        let again = read_safetensors(&path).expect("the rewritten seed reads");
        assert!(again.value_fn_config().is_ok());
    }
    if let Some(seed) = reference_file("softcorridor.pth") {
        let bytes = rezip(&unzip(&std::fs::read(seed).unwrap()));
        let path = case_file("seed.pth", &bytes);
        let model = read_pth(&path).expect("the rezipped seed reads");
        assert!(model.value_fn_config().is_ok());
    }
}
