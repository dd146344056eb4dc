//! Reading the reference's own checkpoints: `torch.save({'args': args, 'state_dict': ...})`.
//!
//! The file is a zip holding `data.pkl`, a pickled dict, and one entry per tensor storage. The
//! tensors come from burn's PyTorch reader under the top-level key `state_dict`. The training
//! settings are in `args`, a pickled `argparse.Namespace`; burn's reader keeps only the type name
//! of such an object and drops its fields, so `args` is read here from `data.pkl` by a small
//! pickle interpreter ([`settings_from_pickle`]) that evaluates nothing: a class is a name, a
//! call is an object of that name, and `BUILD` gives it its state dict.

use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::Read;
use std::path::Path;

use burn::store::pytorch_reader::{DType, PytorchReader};

use super::{ReferenceModel, ReferenceTensor};
use crate::error::{Error, Result};

/// The settings kept from `args`: the fields the reference's safetensors metadata holds.
pub const SETTING_KEYS: [&str; 8] = [
    "data", "m", "nTh", "alph", "nt", "nt_val", "var0", "n_train",
];

/// The fields of `args` that are read but not used: the reference's learning rate (a run here
/// takes its `[train]` schedule), checked so that an absurd one is refused rather than ignored.
pub const UNUSED_KEYS: [&str; 1] = ["lr"];

/// The largest `data.pkl` read for the settings (the reference's are a few KiB).
const MAX_PICKLE_BYTES: u64 = 16 * 1024 * 1024;

/// How deeply pickled containers may nest.
const MAX_DEPTH: usize = 256;

/// What the interpreter may build, in bytes (each value counts [`NODE_COST`] plus its string
/// payload), memo copies included, so that a hostile pickle cannot double a value with every
/// `GET`.
const MAX_COST: usize = 1 << 26;

/// The cost of one value, about its size in memory.
const NODE_COST: usize = 64;

/// Reads a reference checkpoint (`.pth`): the tensors of its `state_dict` and, where its `args`
/// can be read, the settings [`SETTING_KEYS`] from them.
///
/// Settings that cannot be read (no `args`, not a Namespace or dict, a pickle this reader does
/// not follow, a container other than zip) leave the settings empty: the weights are still
/// good, and [`imported_config`](super::imported_config) then asks for `--problem` and `--alph`.
/// Use [`read_pth_settings`] to see why they could not be read.
pub fn read_pth(path: &Path) -> Result<ReferenceModel> {
    let source = path.display().to_string();
    crate::input::check_regular_file(path, "weights", crate::input::MAX_WEIGHT_BYTES)?;
    let reader = PytorchReader::with_top_level_key(path, "state_dict").map_err(|e| {
        Error::Invalid(format!(
            "{source}: not a PyTorch checkpoint with a `state_dict` ({e})"
        ))
    })?;
    let mut tensors = BTreeMap::new();
    for (key, tensor) in reader.tensors() {
        let bytes = tensor
            .read()
            .map_err(|e| Error::Invalid(format!("{source}: key `{key}`: {e}")))?;
        // `read` gives contiguous row-major bytes in native order.
        let values = match tensor.dtype() {
            DType::F32 => bytes
                .chunks_exact(4)
                .map(|c| f32::from_ne_bytes([c[0], c[1], c[2], c[3]]))
                .collect(),
            DType::F64 => bytes
                .chunks_exact(8)
                .map(|c| {
                    f64::from_ne_bytes([c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7]]) as f32
                })
                .collect(),
            other => {
                return Err(Error::Invalid(format!(
                    "{source}: key `{key}` is {other:?}, expected F32 (or F64)"
                )));
            }
        };
        tensors.insert(
            key.clone(),
            ReferenceTensor {
                shape: tensor.shape().to_vec(),
                values,
            },
        );
    }
    let settings = read_pth_settings(path).ok().flatten().unwrap_or_default();
    let unused = if settings.is_empty() {
        BTreeMap::new()
    } else {
        read_pth_unused(path)
    };
    Ok(ReferenceModel {
        source,
        tensors,
        settings,
        unused,
    })
}

/// The settings [`SETTING_KEYS`] from the `args` of the checkpoint at `path`: `Ok(None)` when
/// it has no `args`, an error when its pickle cannot be read.
pub fn read_pth_settings(path: &Path) -> Result<Option<BTreeMap<String, String>>> {
    let bytes = read_data_pkl(path)?;
    settings_from_pickle(&bytes).map_err(|e| pickle_error(path, e))
}

/// The fields [`UNUSED_KEYS`] of the `args` of the checkpoint at `path` (none when they cannot
/// be read: [`read_pth`] leaves the settings empty then).
fn read_pth_unused(path: &Path) -> BTreeMap<String, String> {
    let bytes = read_data_pkl(path).ok().unwrap_or_default();
    args_from_pickle(&bytes, &UNUSED_KEYS)
        .ok()
        .flatten()
        .unwrap_or_default()
}

fn pickle_error(path: &Path, e: String) -> Error {
    Error::Invalid(format!("{}: data.pkl: {e}", path.display()))
}

/// The bytes of the checkpoint's `data.pkl`.
fn read_data_pkl(path: &Path) -> Result<Vec<u8>> {
    let source = path.display().to_string();
    crate::input::check_regular_file(path, "weights", crate::input::MAX_WEIGHT_BYTES)?;
    let file = File::open(path).map_err(|e| Error::io(path, e))?;
    let mut archive = zip::ZipArchive::new(file).map_err(|e| {
        Error::Invalid(format!(
            "{source}: not a zip checkpoint, so its `args` are not read ({e})"
        ))
    })?;
    // torch.save writes `<root>/data.pkl`, the root named after the file.
    let name = archive
        .file_names()
        .filter_map(|n| n.ok())
        .find(|n| n.rsplit('/').next() == Some("data.pkl") && n.matches('/').count() <= 1)
        .map(|n| n.to_string())
        .ok_or_else(|| Error::Invalid(format!("{source}: the zip holds no data.pkl")))?;
    let mut entry = archive
        .by_name(&name)
        .map_err(|e| Error::Invalid(format!("{source}: {name}: {e}")))?;
    if entry.size() > MAX_PICKLE_BYTES {
        return Err(Error::Invalid(format!(
            "{source}: {name} is {} bytes, more than the {MAX_PICKLE_BYTES} read for settings",
            entry.size()
        )));
    }
    let mut bytes = Vec::new();
    entry
        .by_ref()
        .take(MAX_PICKLE_BYTES)
        .read_to_end(&mut bytes)
        .map_err(|e| Error::Invalid(format!("{source}: {name}: {e}")))?;
    Ok(bytes)
}

/// The settings [`SETTING_KEYS`] in the `args` entry of the pickled dict `bytes`; `args` may be
/// an object with a dict state (an `argparse.Namespace`) or a dict. `Ok(None)` when the dict has
/// no `args`.
///
/// Values are written as the reference's metadata writes them: strings as they are, numbers as
/// Python prints them (`32`, `1.0`), lists as `[100.0, 10000.0, ...]`; `None` is left out.
pub fn settings_from_pickle(
    bytes: &[u8],
) -> std::result::Result<Option<BTreeMap<String, String>>, String> {
    args_from_pickle(bytes, &SETTING_KEYS)
}

/// The fields `keys` of the `args` entry of the pickled dict `bytes`, as
/// [`settings_from_pickle`] writes them.
fn args_from_pickle(
    bytes: &[u8],
    keys: &[&str],
) -> std::result::Result<Option<BTreeMap<String, String>>, String> {
    let root = Machine::new(bytes).run()?;
    let Value::Dict(items) = root else {
        return Err(format!("the pickle holds a {}, not a dict", root.kind()));
    };
    let Some(args) = lookup(&items, "args") else {
        return Ok(None);
    };
    let fields = match args {
        Value::Dict(fields) => fields,
        Value::Object {
            state: Some(state),
            class,
        } => match state.as_ref() {
            Value::Dict(fields) => fields,
            other => {
                return Err(format!(
                    "`args` is a {class} whose state is a {}, not a field dict",
                    other.kind()
                ));
            }
        },
        Value::Object { class, state: None } => {
            return Err(format!("`args` is a {class} without fields"));
        }
        other => return Err(format!("`args` is a {}, not a Namespace", other.kind())),
    };
    let settings = keys
        .iter()
        .filter_map(|&key| {
            let text = setting_text(lookup(fields, key)?)?;
            Some((key.to_string(), text))
        })
        .collect();
    Ok(Some(settings))
}

/// The last value under the string key `key` (a later `SETITEM` wins, as in Python).
fn lookup<'v>(items: &'v [(Value, Value)], key: &str) -> Option<&'v Value> {
    items
        .iter()
        .rev()
        .find(|(k, _)| matches!(k, Value::Str(s) if s == key))
        .map(|(_, v)| v)
}

/// A setting's text as the reference's metadata spells it; `None` for `None`. A value that has
/// no such text (an int wider than 64 bits, an object) is kept as `<its kind>`, which no
/// setting parses as, so that using it is an error naming it rather than a silent default.
fn setting_text(value: &Value) -> Option<String> {
    match value {
        Value::None => None,
        Value::Str(s) => Some(s.clone()),
        Value::List(items) | Value::Tuple(items) => {
            let parts = items
                .iter()
                .map(|v| match v {
                    Value::Str(_) | Value::List(_) | Value::Tuple(_) | Value::None => None,
                    v => setting_text(v).filter(|t| !t.starts_with('<')),
                })
                .collect::<Option<Vec<_>>>();
            Some(match parts {
                Some(parts) => format!("[{}]", parts.join(", ")),
                None => format!("<a {} of other values than numbers>", value.kind()),
            })
        }
        Value::Int(i) => Some(i.to_string()),
        Value::Float(f) => Some(format!("{f:?}")),
        Value::Bool(b) => Some(if *b { "True" } else { "False" }.to_string()),
        other => Some(format!("<{}>", other.kind())),
    }
}

/// A pickled value, as far as the settings need one.
#[derive(Debug, Clone, PartialEq)]
enum Value {
    None,
    Bool(bool),
    Int(i64),
    Float(f64),
    Str(String),
    Bytes(Vec<u8>),
    List(Vec<Value>),
    Tuple(Vec<Value>),
    Dict(Vec<(Value, Value)>),
    /// A class or function, by name.
    Global {
        module: String,
        name: String,
    },
    /// An instance made by a call (`REDUCE`, `NEWOBJ`), with the state `BUILD` gave it.
    Object {
        class: String,
        state: Option<Box<Value>>,
    },
    /// What this reader does not represent: a persistent id (a tensor storage), an int wider
    /// than 64 bits.
    Opaque(&'static str),
}

impl Value {
    fn kind(&self) -> &'static str {
        match self {
            Value::None => "None",
            Value::Bool(_) => "bool",
            Value::Int(_) => "int",
            Value::Float(_) => "float",
            Value::Str(_) => "str",
            Value::Bytes(_) => "bytes",
            Value::List(_) => "list",
            Value::Tuple(_) => "tuple",
            Value::Dict(_) => "dict",
            Value::Global { .. } => "class",
            Value::Object { .. } => "object",
            Value::Opaque(what) => what,
        }
    }

    /// The dotted name of a class, or a placeholder for a callable that is not one.
    fn class_name(&self) -> String {
        match self {
            Value::Global { module, name } => format!("{module}.{name}"),
            other => format!("<{}>", other.kind()),
        }
    }
}

/// A stack or memo slot: the value, how deeply it nests and what it cost to build.
#[derive(Debug, Clone)]
struct Entry {
    value: Value,
    depth: usize,
    cost: usize,
    /// The memo index it was stored under, so that `BUILD` can refresh the memo's copy.
    memo: Option<u64>,
}

impl Entry {
    fn scalar(value: Value) -> Self {
        let payload = match &value {
            Value::Str(s) => s.len(),
            Value::Bytes(b) => b.len(),
            Value::Global { module, name } => module.len() + name.len(),
            _ => 0,
        };
        Entry {
            value,
            depth: 0,
            cost: NODE_COST + payload,
            memo: None,
        }
    }
}

/// The pickle virtual machine, over the opcodes of protocols 0 to 5 except those that need a
/// real Python (`INST`, `OBJ`, extension registry, out-of-band buffers).
struct Machine<'a> {
    bytes: &'a [u8],
    pos: usize,
    stack: Vec<Entry>,
    marks: Vec<usize>,
    memo: HashMap<u64, Entry>,
    cost: usize,
}

type Step<T> = std::result::Result<T, String>;

impl<'a> Machine<'a> {
    fn new(bytes: &'a [u8]) -> Self {
        Machine {
            bytes,
            pos: 0,
            stack: Vec::new(),
            marks: Vec::new(),
            memo: HashMap::new(),
            cost: 0,
        }
    }

    fn run(mut self) -> Step<Value> {
        loop {
            let at = self.pos;
            let op = self.byte()?;
            if let Some(value) = self.step(op).map_err(|e| format!("at byte {at}: {e}"))? {
                return Ok(value);
            }
        }
    }

    fn take(&mut self, n: usize) -> Step<&'a [u8]> {
        let end = self
            .pos
            .checked_add(n)
            .filter(|&end| end <= self.bytes.len())
            .ok_or("the pickle ends early")?;
        let out = &self.bytes[self.pos..end];
        self.pos = end;
        Ok(out)
    }

    fn byte(&mut self) -> Step<u8> {
        Ok(self.take(1)?[0])
    }

    fn array<const N: usize>(&mut self) -> Step<[u8; N]> {
        let mut out = [0; N];
        out.copy_from_slice(self.take(N)?);
        Ok(out)
    }

    fn len_u32(&mut self) -> Step<usize> {
        Ok(u32::from_le_bytes(self.array()?) as usize)
    }

    fn len_u64(&mut self) -> Step<usize> {
        usize::try_from(u64::from_le_bytes(self.array()?)).map_err(|_| "length too large".into())
    }

    /// A text argument up to the newline (protocol 0).
    fn line(&mut self) -> Step<String> {
        let rest = &self.bytes[self.pos..];
        let n = rest
            .iter()
            .position(|&b| b == b'\n')
            .ok_or("a text argument has no newline")?;
        let text = String::from_utf8_lossy(&rest[..n])
            .trim_end_matches('\r')
            .to_string();
        self.pos += n + 1;
        Ok(text)
    }

    fn utf8(&mut self, n: usize) -> Step<Value> {
        let bytes = self.take(n)?;
        String::from_utf8(bytes.to_vec())
            .map(Value::Str)
            .map_err(|e| format!("invalid UTF-8 string: {e}"))
    }

    fn charge(&mut self, cost: usize) -> Step<()> {
        self.cost = self.cost.saturating_add(cost);
        if self.cost > MAX_COST {
            return Err("the pickle builds too large a value".into());
        }
        Ok(())
    }

    fn push(&mut self, value: Value) -> Step<()> {
        let entry = Entry::scalar(value);
        self.charge(entry.cost)?;
        self.stack.push(entry);
        Ok(())
    }

    /// Pushes a container made of `children`, nesting one level deeper than they do.
    fn push_container(&mut self, children: &[Entry], value: Value) -> Step<()> {
        let depth = 1 + children.iter().map(|c| c.depth).max().unwrap_or(0);
        if depth > MAX_DEPTH {
            return Err(format!("values nest deeper than {MAX_DEPTH}"));
        }
        let cost = NODE_COST + children.iter().map(|c| c.cost).sum::<usize>();
        self.charge(NODE_COST)?;
        self.stack.push(Entry {
            value,
            depth,
            cost,
            memo: None,
        });
        Ok(())
    }

    fn pop(&mut self) -> Step<Entry> {
        if self.marks.last() == Some(&self.stack.len()) {
            return Err("pop across a mark".into());
        }
        self.stack
            .pop()
            .ok_or_else(|| "pop from an empty stack".into())
    }

    fn pop_mark(&mut self) -> Step<Vec<Entry>> {
        let mark = self.marks.pop().ok_or("no mark on the stack")?;
        Ok(self.stack.split_off(mark))
    }

    fn top(&mut self) -> Step<&mut Entry> {
        if self.marks.last() == Some(&self.stack.len()) {
            return Err("the top of the stack is a mark".into());
        }
        self.stack.last_mut().ok_or_else(|| "empty stack".into())
    }

    /// Adds `items` to the list on top of the stack, or `pairs` to the dict there.
    fn extend_top(&mut self, items: Vec<Entry>, pairs: bool) -> Step<()> {
        let depth = 1 + items.iter().map(|c| c.depth).max().unwrap_or(0);
        let cost: usize = items.iter().map(|c| c.cost).sum();
        let top = self.top()?;
        match (&mut top.value, pairs) {
            (Value::List(list), false) => list.extend(items.into_iter().map(|e| e.value)),
            (Value::Dict(dict), true) => {
                if !items.len().is_multiple_of(2) {
                    return Err("an odd number of items for a dict".into());
                }
                let mut values = items.into_iter().map(|e| e.value);
                while let (Some(k), Some(v)) = (values.next(), values.next()) {
                    dict.push((k, v));
                }
            }
            (other, _) => {
                let kind = other.kind();
                return Err(format!("cannot add items to a {kind}"));
            }
        }
        top.depth = top.depth.max(depth);
        top.cost += cost;
        if top.depth > MAX_DEPTH {
            return Err(format!("values nest deeper than {MAX_DEPTH}"));
        }
        Ok(())
    }

    fn memo_index(&mut self, op: u8) -> Step<u64> {
        Ok(match op {
            b'p' | b'g' => self
                .line()?
                .trim()
                .parse()
                .map_err(|_| "unreadable memo index")?,
            b'q' | b'h' => self.byte()? as u64,
            _ => self.len_u32()? as u64,
        })
    }

    fn put(&mut self, index: u64) -> Step<()> {
        let top = self.top()?;
        top.memo = Some(index);
        let copy = top.clone();
        self.charge(copy.cost)?;
        self.memo.insert(index, copy);
        Ok(())
    }

    fn get(&mut self, index: u64) -> Step<()> {
        let mut entry = self
            .memo
            .get(&index)
            .cloned()
            .ok_or_else(|| format!("memo index {index} is not set"))?;
        self.charge(entry.cost)?;
        entry.memo = None;
        self.stack.push(entry);
        Ok(())
    }

    /// A call `callable(*args)`: nothing is evaluated, except the few calls that rebuild plain
    /// containers or name a class.
    fn call(&mut self, callable: Entry, args: Entry) -> Step<()> {
        let class = callable.value.class_name();
        let value = match (class.as_str(), &args.value) {
            ("collections.OrderedDict", Value::Tuple(a)) if a.is_empty() => Value::Dict(vec![]),
            // Protocol 0 and 1 pickle a plain instance as `_reconstructor(cls, object, None)`.
            ("copy_reg._reconstructor" | "copyreg._reconstructor", Value::Tuple(a))
                if !a.is_empty() =>
            {
                Value::Object {
                    class: a[0].class_name(),
                    state: None,
                }
            }
            _ => Value::Object { class, state: None },
        };
        self.push(value)
    }

    /// Applies `state` to the object on top of the stack (`BUILD`).
    fn build(&mut self, state: Entry) -> Step<()> {
        let top = self.top()?;
        match (&mut top.value, state.value) {
            (Value::Dict(dict), Value::Dict(update)) => dict.extend(update),
            (Value::Object { state: slot, .. }, value) => *slot = Some(Box::new(value)),
            (other, _) => {
                let kind = other.kind();
                return Err(format!("BUILD on a {kind}"));
            }
        }
        top.depth = top.depth.max(state.depth + 1);
        top.cost += state.cost;
        if top.depth > MAX_DEPTH {
            return Err(format!("values nest deeper than {MAX_DEPTH}"));
        }
        // The memo copy was taken before its state was set; Python's memo aliases the object.
        if let Some(index) = top.memo {
            let copy = top.clone();
            self.charge(copy.cost)?;
            self.memo.insert(index, copy);
        }
        Ok(())
    }

    /// Executes one opcode; `Some` with the result at `STOP`.
    fn step(&mut self, op: u8) -> Step<Option<Value>> {
        match op {
            // PROTO n, FRAME n: framing only.
            0x80 => {
                self.byte()?;
            }
            0x95 => {
                self.array::<8>()?;
            }
            b'.' => return self.pop().map(|e| Some(e.value)),
            b'(' => self.marks.push(self.stack.len()),
            b'0' => {
                self.pop()?;
            }
            b'1' => {
                self.pop_mark()?;
            }
            b'2' => {
                let copy = self.top()?.clone();
                self.charge(copy.cost)?;
                self.stack.push(Entry { memo: None, ..copy });
            }
            b'N' => self.push(Value::None)?,
            0x88 => self.push(Value::Bool(true))?,
            0x89 => self.push(Value::Bool(false))?,
            b'J' => {
                let v = i32::from_le_bytes(self.array()?);
                self.push(Value::Int(v.into()))?;
            }
            b'K' => {
                let v = self.byte()?;
                self.push(Value::Int(v.into()))?;
            }
            b'M' => {
                let v = u16::from_le_bytes(self.array()?);
                self.push(Value::Int(v.into()))?;
            }
            0x8a | 0x8b => {
                let n = if op == 0x8a {
                    self.byte()? as usize
                } else {
                    self.len_u32()?
                };
                let bytes = self.take(n)?;
                let value = if n <= 8 {
                    // Little-endian two's complement, sign-extended to 64 bits.
                    let fill = if bytes.last().is_some_and(|b| b & 0x80 != 0) {
                        0xff
                    } else {
                        0
                    };
                    let mut full = [fill; 8];
                    full[..n].copy_from_slice(bytes);
                    Value::Int(i64::from_le_bytes(full))
                } else {
                    Value::Opaque("int wider than 64 bits")
                };
                self.push(value)?;
            }
            b'I' => {
                let text = self.line()?;
                let value = match text.trim() {
                    "01" => Value::Bool(true),
                    "00" => Value::Bool(false),
                    t => Value::Int(t.parse().map_err(|_| format!("unreadable int `{t}`"))?),
                };
                self.push(value)?;
            }
            b'L' => {
                let text = self.line()?;
                let t = text.trim().trim_end_matches('L');
                let value = t
                    .parse()
                    .map(Value::Int)
                    .unwrap_or(Value::Opaque("int wider than 64 bits"));
                self.push(value)?;
            }
            b'F' => {
                let text = self.line()?;
                let v = text
                    .trim()
                    .parse()
                    .map_err(|_| format!("unreadable float `{text}`"))?;
                self.push(Value::Float(v))?;
            }
            b'G' => {
                let v = f64::from_be_bytes(self.array()?);
                self.push(Value::Float(v))?;
            }
            b'X' => {
                let n = self.len_u32()?;
                let v = self.utf8(n)?;
                self.push(v)?;
            }
            0x8c => {
                let n = self.byte()? as usize;
                let v = self.utf8(n)?;
                self.push(v)?;
            }
            0x8d => {
                let n = self.len_u64()?;
                let v = self.utf8(n)?;
                self.push(v)?;
            }
            b'V' => {
                let text = self.line()?;
                self.push(Value::Str(text))?;
            }
            b'S' => {
                let text = self.line()?;
                let t = text.trim();
                let inner = t
                    .strip_prefix('\'')
                    .and_then(|t| t.strip_suffix('\''))
                    .or_else(|| t.strip_prefix('"').and_then(|t| t.strip_suffix('"')))
                    .unwrap_or(t);
                self.push(Value::Str(inner.to_string()))?;
            }
            b'T' | b'U' | b'B' | b'C' | 0x8e | 0x96 => {
                let n = match op {
                    b'U' | b'C' => self.byte()? as usize,
                    b'T' | b'B' => self.len_u32()?,
                    _ => self.len_u64()?,
                };
                let bytes = self.take(n)?.to_vec();
                let value = match op {
                    // Python 2 `str`: text in practice.
                    b'T' | b'U' => Value::Str(String::from_utf8_lossy(&bytes).into_owned()),
                    _ => Value::Bytes(bytes),
                };
                self.push(value)?;
            }
            b']' | 0x8f => self.push_container(&[], Value::List(vec![]))?,
            b'}' => self.push_container(&[], Value::Dict(vec![]))?,
            b')' => self.push_container(&[], Value::Tuple(vec![]))?,
            b'l' | 0x91 => {
                let items = self.pop_mark()?;
                let list = items.iter().map(|e| e.value.clone()).collect();
                self.push_container(&items, Value::List(list))?;
            }
            b't' => {
                let items = self.pop_mark()?;
                let tuple = items.iter().map(|e| e.value.clone()).collect();
                self.push_container(&items, Value::Tuple(tuple))?;
            }
            0x85..=0x87 => {
                let n = (op - 0x84) as usize;
                let mut items = (0..n).map(|_| self.pop()).collect::<Step<Vec<_>>>()?;
                items.reverse();
                let tuple = items.iter().map(|e| e.value.clone()).collect();
                self.push_container(&items, Value::Tuple(tuple))?;
            }
            b'd' => {
                let items = self.pop_mark()?;
                self.push_container(&[], Value::Dict(vec![]))?;
                self.extend_top(items, true)?;
            }
            b'a' => {
                let item = self.pop()?;
                self.extend_top(vec![item], false)?;
            }
            b'e' | 0x90 => {
                let items = self.pop_mark()?;
                self.extend_top(items, false)?;
            }
            b's' => {
                let value = self.pop()?;
                let key = self.pop()?;
                self.extend_top(vec![key, value], true)?;
            }
            b'u' => {
                let items = self.pop_mark()?;
                self.extend_top(items, true)?;
            }
            b'c' => {
                let module = self.line()?;
                let name = self.line()?;
                self.push(Value::Global { module, name })?;
            }
            0x93 => {
                let name = self.pop()?.value;
                let module = self.pop()?.value;
                match (module, name) {
                    (Value::Str(module), Value::Str(name)) => {
                        self.push(Value::Global { module, name })?
                    }
                    _ => return Err("STACK_GLOBAL needs two strings".into()),
                }
            }
            b'R' | 0x81 => {
                let args = self.pop()?;
                let callable = self.pop()?;
                self.call(callable, args)?;
            }
            0x92 => {
                let _kwargs = self.pop()?;
                let args = self.pop()?;
                let callable = self.pop()?;
                self.call(callable, args)?;
            }
            b'b' => {
                let state = self.pop()?;
                self.build(state)?;
            }
            b'P' => {
                self.line()?;
                self.push(Value::Opaque("persistent id"))?;
            }
            b'Q' => {
                self.pop()?;
                self.push(Value::Opaque("persistent id"))?;
            }
            b'p' | b'q' | b'r' => {
                let index = self.memo_index(op)?;
                self.put(index)?;
            }
            0x94 => {
                let index = self.memo.len() as u64;
                self.put(index)?;
            }
            b'g' | b'h' | b'j' => {
                let index = self.memo_index(op)?;
                self.get(index)?;
            }
            other => return Err(format!("unsupported pickle opcode 0x{other:02x}")),
        }
        Ok(None)
    }
}

#[cfg(test)]
mod tests;
