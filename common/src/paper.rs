//! The paper's own printed numbers (Section 4), kept in one place so that tests
//! and reports compare against exactly what was printed.

/// Printed P_θ of CPID (135).
pub const P_THETA_135: [[f64; 3]; 3] = [[2.2220, 0.9223, 0.0183], [0.9223, 1.1954, 0.0441], [0.0183, 0.0441, 0.0241]];
/// Printed Q_θ of CPID (135).
pub const Q_THETA_135: [[f64; 3]; 3] = [[0.7706, 0.1506, 0.1413], [0.1506, 0.6885, 0.0646], [0.1413, 0.0646, 0.2089]];
/// Printed P_x of IBC (137); equal to P_z (136).
pub const P_X_137: [[f64; 3]; 3] = [[1.3252, 0.2021, 0.0348], [0.2021, 1.1050, 0.0442], [0.0348, 0.0442, 0.0335]];
/// Printed Q_x of IBC (137); equal to Q_z (136).
pub const Q_X_137: [[f64; 3]; 3] = [[0.6258, 0.1520, 0.3657], [0.1520, 0.8575, 0.0420], [0.3657, 0.0420, 0.2742]];
/// Printed P_3x of IBC (138).
pub const P3X_138: [[f64; 2]; 2] = [[1.1050, 0.0442], [0.0442, 0.0335]];
/// Printed P_x of AIBC (139).
pub const P_X_139: [[f64; 3]; 3] = [[15.8665, 3.1698, 0.0062], [3.1698, 1.5796, 0.0220], [0.0062, 0.0220, 0.0046]];
/// Printed Q_x of AIBC (139).
pub const Q_X_139: [[f64; 3]; 3] = [[4.4330, 0.7453, 0.1592], [0.7453, 2.1634, 0.0629], [0.1592, 0.0629, 0.1025]];
/// Printed P_3x of AIBC (140).
pub const P3X_140: [[f64; 2]; 2] = [[1.5796, 0.0220], [0.0220, 0.0046]];

/// Table 3: x-direction RMSE (m) of CPID, IBC, AIBC.
pub const TABLE3_RMSE_X: [f64; 3] = [0.0314, 0.0229, 0.0037];
/// Table 3: z-direction RMSE (m) of CPID, IBC, AIBC.
pub const TABLE3_RMSE_Z: [f64; 3] = [0.0055, 0.0145, 0.0043];
