// The page's state in the URL's fragment, so that a link or a reload opens the same view.

let timer = 0;

// Writes the parameters `fill(params)` sets, at most every 150 ms.
export function saveUrl(fill) {
  clearTimeout(timer);
  timer = setTimeout(() => {
    const params = new URLSearchParams();
    fill(params);
    history.replaceState(null, "", `#${params}`);
  }, 150);
}

export const readUrl = () => new URLSearchParams(location.hash.slice(1));
