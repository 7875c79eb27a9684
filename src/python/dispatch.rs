//! The bindings' per-plant enums and the macros that dispatch on them, all generated from the
//! core's one list of plants ([`crate::plant::for_each_plant`]): a plant added there gets a
//! variant in every enum and an arm in every dispatch below, with no edit to the bindings.
//!
//! Each macro first calls `for_each_plant!` on itself with its arguments in parentheses; the
//! `@expand` arm then receives the arguments followed by the plant list.

/// Declares an enum with one variant per plant, named as the plant, holding `$of<Plant, N>`,
/// and its `kind()` (the [`crate::plant::PlantKind`] of the variant).
///
/// ```text
/// type EnvOf<P, const N: usize> = Box<Env<P, N>>;
/// plant_enum!(#[derive(Clone)] pub(crate) enum AnyEnv of EnvOf);
/// // enum AnyEnv { Pendulum(EnvOf<Pendulum, 2>), CartPole(EnvOf<CartPole, 4>) }
/// ```
macro_rules! plant_enum {
    ($(#[$attr:meta])* $vis:vis enum $name:ident of $of:ident) => {
        $crate::plant::for_each_plant!(plant_enum { @expand ($(#[$attr])* $vis enum $name of $of) });
    };
    (@expand ($(#[$attr:meta])* $vis:vis enum $name:ident of $of:ident)
        $($(#[$doc:meta])* [$v:ident: $t:ty, $n:literal, $plant:literal])*) => {
        $(#[$attr])*
        $vis enum $name {
            $($(#[$doc])* $v($of<$t, $n>),)*
        }

        impl $name {
            /// Which plant this is.
            #[allow(dead_code)]
            $vis fn kind(&self) -> $crate::plant::PlantKind {
                match self {
                    $($name::$v(_) => $crate::plant::PlantKind::$v,)*
                }
            }
        }
    };
}

/// Runs `$body` with `$x` bound to what the plant enum's `$value` holds, whichever plant that
/// is: the body is compiled once per plant, with that plant's types. `$value` may be a
/// shared or mutable reference or owned.
///
/// ```text
/// with_plant!(AnyEnv, &self.inner, e => e.time())
/// with_plant!(AnyEnv, &mut self.inner, e => e.seed(seed))
/// ```
macro_rules! with_plant {
    ($enum:ident, $value:expr, $x:pat => $body:expr) => {
        $crate::plant::for_each_plant!(with_plant { @expand ($enum, $value, $x => $body) })
    };
    (@expand ($enum:ident, $value:expr, $x:pat => $body:expr)
        $($(#[$doc:meta])* [$v:ident: $t:ty, $n:literal, $plant:literal])*) => {
        match $value {
            $($enum::$v($x) => $body,)*
        }
    };
}

/// Maps a value of the plant enum `$from` to the same plant's variant of `$to`, whose content
/// is `$body` (with `$x` bound to the content of `$value`).
///
/// ```text
/// let inner = map_plant!(&env.inner, AnyEnv => AnyCtrl, e => Box::new(Controller::learned(mlp, e)?));
/// ```
macro_rules! map_plant {
    ($value:expr, $from:ident => $to:ident, $x:pat => $body:expr) => {
        $crate::plant::for_each_plant!(map_plant { @expand ($value, $from => $to, $x => $body) })
    };
    (@expand ($value:expr, $from:ident => $to:ident, $x:pat => $body:expr)
        $($(#[$doc:meta])* [$v:ident: $t:ty, $n:literal, $plant:literal])*) => {
        match $value {
            $($from::$v($x) => $to::$v($body),)*
        }
    };
}

/// The variant of the plant enum `$to` for the [`crate::plant::PlantKind`] `$kind`, whose
/// content is `$body` (its type, hence the plant's, is inferred from the variant).
///
/// ```text
/// let inner = from_kind!(PlantKind::parse(plant)?, AnyEnv, Box::new(Env::from_bytes(data)?));
/// ```
macro_rules! from_kind {
    ($kind:expr, $to:ident, $body:expr) => {
        $crate::plant::for_each_plant!(from_kind { @expand ($kind, $to, $body) })
    };
    (@expand ($kind:expr, $to:ident, $body:expr)
        $($(#[$doc:meta])* [$v:ident: $t:ty, $n:literal, $plant:literal])*) => {
        match $kind {
            $($crate::plant::PlantKind::$v => $to::$v($body),)*
        }
    };
}

/// Runs `$body` on the contents of two plant-enum values when they hold the same plant, and
/// `$mismatch` when not.
///
/// ```text
/// zip_plant!((AnyCtrl, &self.inner), (AnyEnv, &mut env.inner), (c, e) => rollout(e, c, ..),
///     _ => Err(PyValueError::new_err("another plant")))
/// ```
macro_rules! zip_plant {
    (($a:ident, $va:expr), ($b:ident, $vb:expr), ($x:pat, $y:pat) => $body:expr, _ => $mismatch:expr) => {
        $crate::plant::for_each_plant!(zip_plant { @expand (($a, $va), ($b, $vb), ($x, $y) => $body, _ => $mismatch) })
    };
    (@expand (($a:ident, $va:expr), ($b:ident, $vb:expr), ($x:pat, $y:pat) => $body:expr, _ => $mismatch:expr)
        $($(#[$doc:meta])* [$v:ident: $t:ty, $n:literal, $plant:literal])*) => {
        match ($va, $vb) {
            $(($a::$v($x), $b::$v($y)) => $body,)*
            // Unreachable with a single plant.
            #[allow(unreachable_patterns)]
            _ => $mismatch,
        }
    };
}
