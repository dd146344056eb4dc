//! The multipliers α (terminal, obstacle, interaction) and β (the three HJB penalties).

use serde::{Deserialize, Serialize};

/// α = (α₁, α₂, α₃) weigh G, Q and W; β = (β₁, β₂, β₃) weigh c_HJt, c_HJfin and c_HJgrad.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Multipliers {
    pub alpha: [f32; 3],
    pub beta: [f32; 3],
}

impl Multipliers {
    /// The six numbers in the reference's order α₁ α₂ α₃ β₁ β₂ β₃.
    pub fn to_array(&self) -> [f32; 6] {
        let [a1, a2, a3] = self.alpha;
        let [b1, b2, b3] = self.beta;
        [a1, a2, a3, b1, b2, b3]
    }

    /// From the reference's order α₁ α₂ α₃ β₁ β₂ β₃.
    pub fn from_array(v: [f32; 6]) -> Self {
        Multipliers {
            alpha: [v[0], v[1], v[2]],
            beta: [v[3], v[4], v[5]],
        }
    }
}
