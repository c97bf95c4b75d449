#!/usr/bin/env bash
# Generate the Zenoh credentials of the compose deployment into docker/.secrets/ (gitignored):
#   zenoh_users.txt        router dictionary, one "user:password" per line
#   zenoh-<user>.json5     client config of each identity (sim, controller, viewer, recorder)
# Existing secrets are kept unless --force is given. Files are 0644 inside a 0700 folder:
# compose (without swarm) bind-mounts secrets as they are, and the services run as uid 10001.
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
dir="$here/.secrets"
force=0
[[ "${1:-}" == "--force" ]] && force=1
if [[ -f "$dir/zenoh_users.txt" && $force == 0 ]]; then
  echo "secrets exist in $dir (use --force to regenerate)"
  exit 0
fi
mkdir -p "$dir"
chmod 700 "$dir"
umask 022
: > "$dir/zenoh_users.txt"
for user in sim controller viewer recorder; do
  pw="$(head -c 64 /dev/urandom | od -An -tx1 | tr -d ' \n' | head -c 40)"
  printf '%s:%s\n' "$user" "$pw" >> "$dir/zenoh_users.txt"
  grep -v "^//" "$here/zenoh/client.template.json5" | sed -e "s/@USER@/$user/" -e "s/@PASSWORD@/$pw/" \
    > "$dir/zenoh-$user.json5"
done
chmod 644 "$dir"/*
echo "wrote $(ls "$dir" | wc -l) files to $dir"
