#!/bin/bash
# Alternates two release builds (/tmp/vop-old-rel, /tmp/vop-new-rel) on /tmp/mixed (a folder of
# symlinks to every ../shared/data/*/images) with every verification spilled to disk
# (--verification-memory 0), three repeats; prints wall and the -v stage times, then checks that
# the pairs and the database tables are identical. docs/benchmarks.md, "The spilled verifications read
# back in parallel".
cd /tmp
for r in 1 2 3; do
  for b in old new; do
    rm -f /tmp/b_$b.db /tmp/b_$b.txt
    s=$(date +%s.%N)
    /tmp/vop-$b-rel -v --threads 2 pairs /tmp/mixed --out /tmp/b_$b.txt --database /tmp/b_$b.db --verification-memory 0 2> /tmp/b_$b.err
    e=$(date +%s.%N)
    db=$(grep -o "stage database matches: [0-9]* steps in [0-9.]* s" /tmp/b_$b.err | grep -o "[0-9.]* s$")
    ra=$(grep -o "stage ransac: [0-9]* steps in [0-9.]* s" /tmp/b_$b.err | grep -o "[0-9.]* s$")
    echo "repeat $r $b wall $(echo "$e - $s" | bc) database_matches $db ransac $ra"
  done
done
cmp /tmp/b_old.txt /tmp/b_new.txt && echo "pairs identical"
for t in two_view_geometries matches; do
  a=$(sqlite3 /tmp/b_old.db "select * from $t order by pair_id" 2>/dev/null | sha256sum); b=$(sqlite3 /tmp/b_new.db "select * from $t order by pair_id" 2>/dev/null | sha256sum)
  [ "$a" = "$b" ] && echo "$t identical" || echo "$t DIFFER"
done
