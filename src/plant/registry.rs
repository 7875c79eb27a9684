//! The plants the core knows, by name: what the bindings dispatch on and export to Python
//! (`oasmc_gym._core.PLANTS`). [`for_each_plant`] holds the one list of plants; [`PlantKind`]
//! and the bindings' per-plant enums are generated from it, and [`RegisteredPlant`] gathers
//! what the bindings need of a plant beyond its [`Plant`] impl.

use nalgebra::SVector;

use super::{CartPole, CartPoleModel, ParamBound, Pendulum, Plant};
use crate::batch::BatchEnv;
use crate::error::{Error, Result};
use crate::render::{render_cartpole, render_pendulum, Overlay};

/// Calls the macro `$callback` with the core's plants, one `[Variant: Type, N, "name"]`
/// group each (doc attributes first), after the tokens given in braces. The one list of
/// plants: adding a plant adds a group here (and a [`RegisteredPlant`] impl).
///
/// ```text
/// macro_rules! names {
///     ($($(#[$doc:meta])* [$v:ident: $t:ty, $n:literal, $name:literal])*) => { [$($name),*] };
/// }
/// let names = for_each_plant!(names {}); // ["pendulum", "cartpole"]
/// ```
macro_rules! for_each_plant {
    ($callback:ident { $($extra:tt)* }) => {
        $callback! {
            $($extra)*
            /// The disturbed damped pendulum (the paper's eq. 27), state `[θ, θ̇]`.
            [Pendulum: $crate::plant::Pendulum, 2, "pendulum"]
            /// The cart-pole (eq. 42 as corrected), state `[x, ẋ, θ, θ̇]`.
            [CartPole: $crate::plant::CartPole, 4, "cartpole"]
        }
    };
}
pub(crate) use for_each_plant;

/// What the bindings need of a registered plant beyond [`Plant`]: its construction from the
/// `model` argument, its model's name, its batches' fast path and its drawing.
pub trait RegisteredPlant<const N: usize>: Plant<N> {
    /// The default nominal plant for the constructor's `model` argument (plants with one
    /// model ignore it).
    fn nominal(model: &str) -> Result<Self>;
    /// The model's name, for plants with several models (`None` otherwise).
    fn model_name(&self) -> Option<&'static str> {
        None
    }
    /// Switches a batch of this plant to its SIMD lanes ([`BatchEnv::enable_lanes`], for a
    /// [`super::LanePlant`]); a plant without lanes leaves the batch as it is.
    fn enable_lanes(batch: &mut BatchEnv<Self, N>);
    /// An RGB frame (`width · height · 3` bytes) of state `x` with the overlay `o`;
    /// `x_threshold` is the half-width of a track, for plants that have one.
    fn render(
        &self,
        x: &SVector<f64, N>,
        o: &Overlay,
        x_threshold: f64,
        width: u32,
        height: u32,
    ) -> Result<Vec<u8>>;
}

impl RegisteredPlant<2> for Pendulum {
    fn nominal(_model: &str) -> Result<Self> {
        Ok(Pendulum::default())
    }

    fn enable_lanes(batch: &mut BatchEnv<Self, 2>) {
        batch.enable_lanes();
    }

    fn render(
        &self,
        x: &SVector<f64, 2>,
        o: &Overlay,
        _x_threshold: f64,
        width: u32,
        height: u32,
    ) -> Result<Vec<u8>> {
        render_pendulum(self, x, o, width, height)
    }
}

impl RegisteredPlant<4> for CartPole {
    fn nominal(model: &str) -> Result<Self> {
        Ok(CartPole {
            model: CartPoleModel::parse(model)?,
            ..CartPole::default()
        })
    }

    fn model_name(&self) -> Option<&'static str> {
        Some(self.model.name())
    }

    fn enable_lanes(batch: &mut BatchEnv<Self, 4>) {
        batch.enable_lanes();
    }

    fn render(
        &self,
        x: &SVector<f64, 4>,
        o: &Overlay,
        x_threshold: f64,
        width: u32,
        height: u32,
    ) -> Result<Vec<u8>> {
        render_cartpole(self, x, o, x_threshold, width, height)
    }
}

macro_rules! plant_kind {
    ($($(#[$doc:meta])* [$v:ident: $t:ty, $n:literal, $name:literal])*) => {
        /// One of the core's plants.
        #[derive(Debug, Clone, Copy, PartialEq, Eq)]
        pub enum PlantKind {
            $($(#[$doc])* $v,)*
        }

        impl PlantKind {
            /// Every plant, in the order the docs list them.
            pub const ALL: &'static [PlantKind] = &[$(PlantKind::$v),*];

            /// The plant's name (`"pendulum"`, `"cartpole"`).
            pub fn name(self) -> &'static str {
                match self {
                    $(PlantKind::$v => $name,)*
                }
            }

            /// The state's names (its dimension is their count).
            pub fn state_names(self) -> &'static [&'static str] {
                match self {
                    $(PlantKind::$v => &<$t as Plant<$n>>::STATE_NAMES,)*
                }
            }

            /// The physical parameters, by name.
            pub fn param_names(self) -> &'static [&'static str] {
                match self {
                    $(PlantKind::$v => <$t as Plant<$n>>::PARAM_NAMES,)*
                }
            }

            /// The range of each parameter, in [`PlantKind::param_names`] order (what the
            /// plant's `set_param` and `validate` enforce).
            pub fn param_bounds(self) -> &'static [(&'static str, ParamBound)] {
                match self {
                    $(PlantKind::$v => <$t as Plant<$n>>::PARAM_BOUNDS,)*
                }
            }

            /// The state indices that are positions (the rest are their rates).
            pub fn position_indices(self) -> &'static [usize] {
                match self {
                    $(PlantKind::$v => <$t as Plant<$n>>::POSITION_INDICES,)*
                }
            }
        }
    };
}
for_each_plant!(plant_kind {});

impl PlantKind {
    /// The plant called `name`, or an [`Error::Unknown`] listing the known names.
    pub fn parse(name: &str) -> Result<Self> {
        Self::ALL
            .iter()
            .copied()
            .find(|k| k.name() == name)
            .ok_or_else(|| Error::Unknown {
                what: "plant".into(),
                name: name.into(),
                allowed: Self::ALL.iter().map(|k| k.name()).collect::<Vec<_>>().join(", "),
            })
    }

    /// The state dimension N.
    pub fn dim(self) -> usize {
        self.state_names().len()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_round_trip_and_unknown_names_list_the_plants() {
        for &k in PlantKind::ALL {
            assert_eq!(PlantKind::parse(k.name()).unwrap(), k);
        }
        assert_eq!((PlantKind::Pendulum.dim(), PlantKind::CartPole.dim()), (2, 4));
        let e = PlantKind::parse("acrobot").unwrap_err().to_string();
        assert_eq!(e, "unknown plant \"acrobot\": expected one of pendulum, cartpole");
    }

    /// The `RegisteredPlant` of docs/extending.md, section 1c, as the guide writes it
    /// (extracted by build.rs).
    #[cfg(extending_examples)]
    mod extending_example {
        use super::*;
        use crate::plant::oscillator::Oscillator;

        include!(concat!(env!("OUT_DIR"), "/extending_2.rs"));

        #[test]
        fn the_guides_registered_plant_builds_and_refuses_to_render() {
            assert_eq!(Oscillator::nominal("anything").unwrap(), Oscillator::default());
            assert_eq!(Oscillator::default().model_name(), None);
            let o = Overlay {
                u: 0.0,
                u_max: 1.0,
                d: 0.0,
                d_scale: 1.0,
                t: 0.0,
            };
            let e = Oscillator::default()
                .render(&SVector::zeros(), &o, 1.0, 8, 8)
                .unwrap_err();
            assert!(e.to_string().contains("not available for the oscillator"), "{e}");
        }
    }

    #[test]
    fn every_parameter_has_its_range_and_the_ranges_are_what_set_param_enforces() {
        macro_rules! check {
            ($($(#[$doc:meta])* [$v:ident: $t:ty, $n:literal, $name:literal])*) => {$(
                let names: Vec<_> = PlantKind::$v.param_bounds().iter().map(|(n, _)| *n).collect();
                assert_eq!(names, PlantKind::$v.param_names(), "{}", $name);
                for &(p, range) in PlantKind::$v.param_bounds() {
                    let (low, high, low_inclusive) = range.bounds();
                    let mut plant = <$t>::default();
                    let below = if low_inclusive { -f64::MIN_POSITIVE } else { low };
                    let inside = if low_inclusive { low } else { f64::MIN_POSITIVE };
                    for (v, ok) in [(below, false), (inside, true), (high, true), (f64::INFINITY, false), (f64::NAN, false)] {
                        assert_eq!(Plant::<$n>::set_param(&mut plant, p, v).is_ok(), ok, "{} {p} = {v}", $name);
                    }
                    assert!(Plant::<$n>::validate(&plant).is_ok());
                }
            )*};
        }
        for_each_plant!(check {});
    }

    #[test]
    fn the_list_passes_every_plant_to_a_callback() {
        macro_rules! names {
            ($($(#[$doc:meta])* [$v:ident: $t:ty, $n:literal, $name:literal])*) => { [$($name),*] };
        }
        assert_eq!(for_each_plant!(names {}), ["pendulum", "cartpole"]);
        assert_eq!(PlantKind::ALL, [PlantKind::Pendulum, PlantKind::CartPole]);
    }
}
