// The live samples: one ring per channel, filled by telemetry frames, read by the plots.

export class SampleStore {
  private readonly rings = new Map<string, Float64Array>();
  private head = 0; // samples written in all
  lost = 0;
  framesReceived = 0;
  latest: Record<string, number> = {};

  constructor(readonly capacity: number) {}

  push(channels: readonly string[], data: ArrayLike<number>[], lost: number): void {
    this.framesReceived += 1;
    this.lost += lost;
    const n = data[0]?.length ?? 0;
    channels.forEach((name, c) => {
      let ring = this.rings.get(name);
      if (!ring) {
        ring = new Float64Array(this.capacity);
        this.rings.set(name, ring);
      }
      const src = data[c];
      if (!src) throw new Error(`telemetry: a frame without channel ${name}'s data`);
      for (let i = 0; i < n; i++) ring[(this.head + i) % this.capacity] = src[i] ?? NaN;
      if (n) this.latest[name] = src[n - 1] ?? NaN;
    });
    this.head += n;
  }

  /** Samples written in all: changes when a frame brings new ones (the plots redraw only then). */
  get written(): number {
    return this.head;
  }

  get size(): number {
    return Math.min(this.head, this.capacity);
  }

  /** The samples of the last `windowS` seconds (by t_s), oldest first, per asked channel. */
  window(names: readonly string[], windowS: number): Float64Array[] {
    const t = this.rings.get("t_s");
    const size = this.size;
    if (!t || size === 0) return names.map(() => new Float64Array(0));
    const newest = this.at(t, this.head - 1);
    // Binary search for the first sample inside the window (t is increasing in the ring).
    let lo = 0;
    let hi = size;
    const start = this.head - size;
    while (lo < hi) {
      const mid = (lo + hi) >> 1;
      if (this.at(t, start + mid) < newest - windowS) lo = mid + 1;
      else hi = mid;
    }
    const count = size - lo;
    return names.map((name) => {
      const ring = this.rings.get(name);
      const out = new Float64Array(count);
      if (ring) for (let i = 0; i < count; i++) out[i] = this.at(ring, start + lo + i);
      return out;
    });
  }

  /** A ring's sample by its running index (every slot holds a number: the NaN never shows). */
  private at(ring: Float64Array, i: number): number {
    return ring[i % this.capacity] ?? NaN;
  }

  clear(): void {
    this.head = 0;
  }
}
