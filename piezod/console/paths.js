// Paths the page keeps while a job runs: bounded in memory however long the job (10⁶ segments and more).

/**
 * Points in order, at most `capacity` of them: when full, every other point is dropped and from then on
 * only every `stride`-th point offered is kept (the latest one is always drawn, as `last`).
 */
export class BoundedPath {
  constructor(capacity = 50000) {
    this.capacity = capacity;
    this.xy = new Float64Array(2 * capacity);
    this.length = 0;
    this.stride = 1;
    this.offered = 0;
    this.last = null;
  }

  clear() {
    this.length = 0;
    this.stride = 1;
    this.offered = 0;
    this.last = null;
  }

  push(x, y) {
    if (!Number.isFinite(x) || !Number.isFinite(y)) return;
    this.last = [x, y];
    if (this.offered++ % this.stride !== 0) return;
    if (this.length === this.capacity) {
      const xy = this.xy;
      for (let i = 0, j = 0; j < this.length; i += 1, j += 2) {
        xy[2 * i] = xy[2 * j];
        xy[2 * i + 1] = xy[2 * j + 1];
      }
      this.length = Math.ceil(this.length / 2);
      this.stride *= 2;
    }
    this.xy[2 * this.length] = x;
    this.xy[2 * this.length + 1] = y;
    this.length += 1;
  }

  /** [[x, y], ...] rows, e.g. a trace's samples. */
  extend(rows, xAt = 0, yAt = 1) {
    for (const row of rows) this.push(row[xAt], row[yAt]);
  }
}

/** The distance from (x, y) to the nearest of polylines given as [[x, y], ...] point lists. */
export function distanceToPolylines(polylines, x, y) {
  let best = Infinity;
  for (const line of polylines) {
    for (let i = 1; i < line.length; i += 1) {
      const [ax, ay] = line[i - 1];
      const [bx, by] = line[i];
      const ex = bx - ax;
      const ey = by - ay;
      const length2 = ex * ex + ey * ey;
      const t = length2 > 0 ? Math.min(Math.max(((x - ax) * ex + (y - ay) * ey) / length2, 0), 1) : 0;
      const dx = ax + t * ex - x;
      const dy = ay + t * ey - y;
      best = Math.min(best, dx * dx + dy * dy);
    }
  }
  return Math.sqrt(best);
}
