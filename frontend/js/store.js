// A small shared store: the state one view's components read and write.
// `set` merges a patch and tells the subscribers of the keys that changed,
// synchronously, so a component never sees a half-updated view.

export function createStore(initial = {}) {
  let state = { ...initial };
  const subs = new Set(); // {fn, keys}

  return {
    get: (key) => (key === undefined ? state : state[key]),
    /** Merge `patch`; subscribers run when one of their keys changed (by identity). */
    set(patch) {
      const changed = Object.keys(patch).filter((k) => state[k] !== patch[k]);
      if (!changed.length) return;
      state = { ...state, ...patch };
      for (const sub of [...subs]) {
        if (!sub.keys || sub.keys.some((k) => changed.includes(k))) sub.fn(state, changed);
      }
    },
    /** Subscribe to some keys (all when omitted); returns the unsubscribe function. */
    subscribe(keys, fn) {
      const sub = { fn, keys: keys ? [].concat(keys) : null };
      subs.add(sub);
      return () => subs.delete(sub);
    },
  };
}
