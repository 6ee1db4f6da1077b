// Small 3-vector / 3×3 matrix math for the orientation drawings (plain arrays).

export const dot = (a, b) => a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
export const cross = (a, b) => [
  a[1] * b[2] - a[2] * b[1],
  a[2] * b[0] - a[0] * b[2],
  a[0] * b[1] - a[1] * b[0],
];
export const norm = (a) => Math.hypot(a[0], a[1], a[2]);

/** Unit vector along `a`, or null when `a` is missing, not finite or ~zero. */
export function unit(a) {
  if (!Array.isArray(a) || a.length !== 3 || !a.every(Number.isFinite)) return null;
  const n = norm(a);
  return n > 1e-9 ? [a[0] / n, a[1] / n, a[2] / n] : null;
}

/** Angle between two directions, degrees (null if either is missing). */
export function angleDeg(a, b) {
  const ua = unit(a);
  const ub = unit(b);
  if (!ua || !ub) return null;
  return (Math.acos(Math.max(-1, Math.min(1, dot(ua, ub)))) * 180) / Math.PI;
}

/** Apply 3×3 matrix `m` (rows) to vector `v`. */
export const apply = (m, v) => [dot(m[0], v), dot(m[1], v), dot(m[2], v)];

/**
 * The smallest rotation taking body direction `g` (what the accelerometer reads
 * at rest, pointing up) to world up [0, 0, 1]: the device drawn with it sits the
 * way the operator holds it (its heading is unobservable and left arbitrary).
 * @returns {number[][]} 3×3 rotation, body → world
 */
export function bodyToWorld(g) {
  const u = unit(g) || [0, 0, 1];
  const up = [0, 0, 1];
  const c = dot(u, up);
  let k = cross(u, up);
  const s = norm(k);
  if (s < 1e-9) {
    if (c > 0) return [[1, 0, 0], [0, 1, 0], [0, 0, 1]];
    // upside down: turned over about body x
    return [[1, 0, 0], [0, -1, 0], [0, 0, -1]];
  }
  k = [k[0] / s, k[1] / s, k[2] / s];
  // Rodrigues: R = I + sinθ [k]× + (1 − cosθ) [k]×²
  const [x, y, z] = k;
  const v = 1 - c;
  return [
    [c + x * x * v, x * y * v - z * s, x * z * v + y * s],
    [y * x * v + z * s, c + y * y * v, y * z * v - x * s],
    [z * x * v - y * s, z * y * v + x * s, c + z * z * v],
  ];
}

/** Which body axis points up for gravity reading `g`, e.g. "+Z" (null if unknown). */
export function upAxis(g) {
  const u = unit(g);
  if (!u) return null;
  let best = 0;
  for (let i = 1; i < 3; i += 1) if (Math.abs(u[i]) > Math.abs(u[best])) best = i;
  return `${u[best] >= 0 ? "+" : "−"}${"XYZ"[best]}`;
}
