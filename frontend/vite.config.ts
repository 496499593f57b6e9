// The web app is served by the backend from dist/ (backend/api/app.py); `vite` alone proxies
// the API to a running `forgetrace demo` for development.
import { defineConfig } from "vite";

export default defineConfig({
  build: {
    outDir: "dist",
    emptyOutDir: true,
    // No inline scripts or data: URIs in the output: the backend's CSP allows only 'self'.
    assetsInlineLimit: 0,
    modulePreload: { polyfill: false },
    sourcemap: false,
  },
  server: {
    proxy: { "/api": { target: "http://127.0.0.1:8000", changeOrigin: false } },
  },
});
