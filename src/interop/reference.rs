//! Weights in the reference's layout, and their conversion to and from [`ValueFn`].

use std::collections::BTreeMap;

use burn::module::Param;
use burn::tensor::{Device, Tensor};

use crate::error::{Error, Result};
use crate::problem::Multipliers;
use crate::tensor_io::{matrix, values};
use crate::value_fn::{ValueFn, ValueFnConfig};

/// One tensor: its shape and row-major values.
#[derive(Debug, Clone, PartialEq)]
pub struct ReferenceTensor {
    pub shape: Vec<usize>,
    pub values: Vec<f32>,
}

/// A reference model: its tensors by key and the training settings that came with it.
#[derive(Debug, Clone, Default)]
pub struct ReferenceModel {
    /// Where it was read from, for error messages.
    pub source: String,
    pub tensors: BTreeMap<String, ReferenceTensor>,
    /// Settings as strings (`data`, `m`, `nTh`, `alph`, `nt`, `nt_val`, `var0`, `n_train`).
    pub settings: BTreeMap<String, String>,
    /// Settings the file carries that an import reads only to check them (a `.pth`'s `lr`).
    pub unused: BTreeMap<String, String>,
}

impl ReferenceModel {
    fn tensor(&self, key: &str, shape: &[usize]) -> Result<&ReferenceTensor> {
        let t = self.tensors.get(key).ok_or_else(|| {
            Error::Invalid(format!(
                "{}: missing key `{key}` (found: {})",
                self.source,
                self.tensors.keys().cloned().collect::<Vec<_>>().join(", ")
            ))
        })?;
        if t.shape != shape {
            return Err(Error::Invalid(format!(
                "{}: key `{key}` has shape {:?}, expected {:?}",
                self.source, t.shape, shape
            )));
        }
        let bad = t.values.iter().filter(|v| !v.is_finite()).count();
        if bad > 0 {
            return Err(Error::Invalid(format!(
                "{}: key `{key}` holds {bad} values that are NaN or infinite; these are not \
                 usable weights",
                self.source
            )));
        }
        Ok(t)
    }

    /// The problem name in the settings (`data`), if any.
    pub fn problem_name(&self) -> Option<&str> {
        self.settings.get("data").map(String::as_str)
    }

    /// The six multipliers α₁ α₂ α₃ β₁ β₂ β₃ in the settings (`alph`), if any.
    pub fn multipliers(&self) -> Result<Option<Multipliers>> {
        let Some(text) = self.settings.get("alph") else {
            return Ok(None);
        };
        let inner = text.trim().trim_start_matches('[').trim_end_matches(']');
        let v: Vec<f32> = inner
            .split(',')
            .map(|s| s.trim().parse::<f32>())
            .collect::<std::result::Result<_, _>>()
            .map_err(|_| Error::Invalid(format!("{}: unreadable `alph` = {text}", self.source)))?;
        let arr: [f32; 6] = v.try_into().map_err(|v: Vec<f32>| {
            Error::Invalid(format!(
                "{}: `alph` has {} numbers, expected 6",
                self.source,
                v.len()
            ))
        })?;
        Ok(Some(Multipliers::from_array(arr)))
    }

    /// A numeric setting, if present.
    pub fn setting<T: std::str::FromStr>(&self, key: &str) -> Result<Option<T>> {
        match self.settings.get(key) {
            None => Ok(None),
            Some(text) => text.trim().parse().map(Some).map_err(|_| {
                Error::Invalid(format!(
                    "{}: unreadable setting `{key}` = {text}",
                    self.source
                ))
            }),
        }
    }

    /// The shape of Φ these tensors hold: d from `A`, m from `w.weight`, n_th from the layers.
    pub fn value_fn_config(&self) -> Result<ValueFnConfig> {
        let w = self
            .tensors
            .get("w.weight")
            .ok_or_else(|| Error::Invalid(format!("{}: missing key `w.weight`", self.source)))?;
        let k0 = self.tensors.get("N.layers.0.weight").ok_or_else(|| {
            Error::Invalid(format!("{}: missing key `N.layers.0.weight`", self.source))
        })?;
        let m = *w.shape.last().unwrap_or(&0);
        let d1 = *k0.shape.last().unwrap_or(&0);
        let n_th = (0..)
            .take_while(|i| self.tensors.contains_key(&format!("N.layers.{i}.weight")))
            .count();
        if d1 < 2 || m == 0 || n_th < 2 {
            return Err(Error::Invalid(format!(
                "{}: not a NeuralOC value function (d+1 = {d1}, m = {m}, {n_th} layers)",
                self.source
            )));
        }
        Ok(ValueFnConfig { d: d1 - 1, m, n_th })
    }

    /// Builds Φ of shape `config` from these tensors, checking every key and shape.
    pub fn to_value_fn(&self, config: ValueFnConfig, device: &Device) -> Result<ValueFn> {
        let (d1, m, r) = (config.d + 1, config.m, config.rank());
        let param = |t: Tensor<2>| Param::from_tensor(t);
        let mut k = Vec::with_capacity(config.n_th);
        let mut k_bias = Vec::with_capacity(config.n_th);
        for i in 0..config.n_th {
            let fan_in = if i == 0 { d1 } else { m };
            let wt = self.tensor(&format!("N.layers.{i}.weight"), &[m, fan_in])?;
            let bt = self.tensor(&format!("N.layers.{i}.bias"), &[m])?;
            k.push(param(
                matrix(wt.values.clone(), m, fan_in, device).transpose(),
            ));
            k_bias.push(param(matrix(bt.values.clone(), 1, m, device)));
        }
        let a = self.tensor("A", &[r, d1])?;
        let b = self.tensor("c.weight", &[1, d1])?;
        let c = self.tensor("c.bias", &[1])?;
        let w = self.tensor("w.weight", &[1, m])?;
        Ok(ValueFn {
            k,
            k_bias,
            w: param(matrix(w.values.clone(), 1, m, device)),
            a: param(matrix(a.values.clone(), r, d1, device).transpose()),
            b: param(matrix(b.values.clone(), 1, d1, device)),
            c: param(matrix(c.values.clone(), 1, 1, device)),
            d: config.d,
            m,
            n_th: config.n_th,
        })
    }

    /// The tensors of `value_fn` in the reference's keys and layout.
    pub fn from_value_fn(value_fn: &ValueFn) -> BTreeMap<String, ReferenceTensor> {
        let mut out = BTreeMap::new();
        let mut put = |key: String, t: Tensor<2>, shape: Vec<usize>| {
            out.insert(
                key,
                ReferenceTensor {
                    shape,
                    values: values(t),
                },
            );
        };
        let (d1, m, r) = (value_fn.d + 1, value_fn.m, value_fn.rank());
        for (i, (k, kb)) in value_fn.k.iter().zip(&value_fn.k_bias).enumerate() {
            let fan_in = if i == 0 { d1 } else { m };
            put(
                format!("N.layers.{i}.weight"),
                k.val().transpose(),
                vec![m, fan_in],
            );
            put(format!("N.layers.{i}.bias"), kb.val(), vec![m]);
        }
        put("A".into(), value_fn.a.val().transpose(), vec![r, d1]);
        put("c.weight".into(), value_fn.b.val(), vec![1, d1]);
        put("c.bias".into(), value_fn.c.val(), vec![1]);
        put("w.weight".into(), value_fn.w.val(), vec![1, m]);
        out
    }
}
