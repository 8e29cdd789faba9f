/**
 * Time spent on an image, sent with each save as seconds_spent (the time for that revision).
 * Only active time counts: the page visible and some input in the last IDLE_MS, so a labeler who
 * leaves for lunch does not make an image look expensive.
 */

const IDLE_MS = 60_000;

export function createClock() {
  let pending = 0; // seconds not yet saved
  let lastTick = performance.now();
  let lastActivity = lastTick;
  const onVisibility = () => tick();

  function tick() {
    const now = performance.now();
    if (document.visibilityState === 'visible' && now - lastActivity < IDLE_MS) pending += (now - lastTick) / 1000;
    lastTick = now;
  }

  const timer = setInterval(tick, 1000);
  document.addEventListener('visibilitychange', onVisibility);
  return {
    /** Some input happened: count the time since the last tick, and keep counting. */
    activity() {
      tick();
      lastActivity = performance.now();
    },
    /** The seconds to send now; they are gone from the clock until `giveBack`. */
    take() {
      tick();
      const seconds = Math.round(pending * 10) / 10;
      pending = 0;
      return seconds;
    },
    /** A save failed: its seconds are still unsaved. */
    giveBack(seconds) {
      pending += seconds;
    },
    add(seconds) {
      pending += seconds;
    },
    get pending() {
      tick();
      return pending;
    },
    stop() {
      clearInterval(timer);
      document.removeEventListener('visibilitychange', onVisibility);
    },
  };
}
