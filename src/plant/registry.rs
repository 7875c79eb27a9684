//! The plants the core knows, by name: what the bindings dispatch on and export to Python
//! (`oasmc_gym._core.PLANTS`). Adding a plant adds a variant here; the compiler then points at
//! every `match` that must learn it.

use super::{CartPole, Pendulum, Plant};
use crate::error::{Error, Result};

/// One of the core's plants.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PlantKind {
    /// The disturbed damped pendulum (the paper's eq. 27), state `[θ, θ̇]`.
    Pendulum,
    /// The cart-pole (eq. 42 as corrected), state `[x, ẋ, θ, θ̇]`.
    CartPole,
}

impl PlantKind {
    /// Every plant, in the order the docs list them.
    pub const ALL: [PlantKind; 2] = [PlantKind::Pendulum, PlantKind::CartPole];

    /// The plant's name (`"pendulum"`, `"cartpole"`).
    pub fn name(self) -> &'static str {
        match self {
            PlantKind::Pendulum => "pendulum",
            PlantKind::CartPole => "cartpole",
        }
    }

    /// The plant called `name`, or an [`Error::Unknown`] listing the known names.
    pub fn parse(name: &str) -> Result<Self> {
        Self::ALL
            .into_iter()
            .find(|k| k.name() == name)
            .ok_or_else(|| Error::Unknown {
                what: "plant".into(),
                name: name.into(),
                allowed: Self::ALL.map(PlantKind::name).join(", "),
            })
    }

    /// The state's names (its dimension is their count).
    pub fn state_names(self) -> &'static [&'static str] {
        match self {
            PlantKind::Pendulum => &<Pendulum as Plant<2>>::STATE_NAMES,
            PlantKind::CartPole => &<CartPole as Plant<4>>::STATE_NAMES,
        }
    }

    /// The state dimension N.
    pub fn dim(self) -> usize {
        self.state_names().len()
    }

    /// The physical parameters, by name.
    pub fn param_names(self) -> &'static [&'static str] {
        match self {
            PlantKind::Pendulum => <Pendulum as Plant<2>>::PARAM_NAMES,
            PlantKind::CartPole => <CartPole as Plant<4>>::PARAM_NAMES,
        }
    }

    /// The state indices that are positions (the rest are their rates).
    pub fn position_indices(self) -> &'static [usize] {
        match self {
            PlantKind::Pendulum => <Pendulum as Plant<2>>::POSITION_INDICES,
            PlantKind::CartPole => <CartPole as Plant<4>>::POSITION_INDICES,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_round_trip_and_unknown_names_list_the_plants() {
        for k in PlantKind::ALL {
            assert_eq!(PlantKind::parse(k.name()).unwrap(), k);
        }
        assert_eq!((PlantKind::Pendulum.dim(), PlantKind::CartPole.dim()), (2, 4));
        let e = PlantKind::parse("acrobot").unwrap_err().to_string();
        assert_eq!(e, "unknown plant \"acrobot\": expected one of pendulum, cartpole");
    }
}
