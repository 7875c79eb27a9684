//! The paper's controllers: LQR (eqs. 19–21), sliding mode control
//! (eqs. 2–6, 23–24, 33–34, 44–48) and OASMC (eqs. 22, 25–26, 35–41, 49–50).

pub mod lqr;
